site_name: stereopipe
site_description: Stereo calibration and image pairs to metric depth, point clouds and meshes.
docs_dir: docs
site_dir: site
strict: true
theme:
  name: readthedocs
  navigation_depth: 3
nav:
  - Getting started: index.md
  - Calibration formats and conventions: calibration.md
  - "Tutorial: metric depth of a Middlebury scene": tutorial-middlebury.md
  - Command line: cli.md
  - Troubleshooting: troubleshooting.md
  - Library API:
      - Overview: api/index.md
      - Calibration (calib): api/calib.md
      - Frame and pipeline: api/pipeline.md
      - Rectification: api/rectify.md
      - Disparity matchers: api/matchers.md
      - Depth: api/depth.md
      - Point cloud: api/pointcloud.md
      - Mesh: api/mesh.md
      - Export: api/export.md
      - CFP-Net network: api/cfpnet.md
markdown_extensions:
  - toc:
      permalink: true
  - admonition
  - tables
  - fenced_code
  - mkdocs-click
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # static analysis (griffe): the packages are parsed, never imported, so the build needs
          # neither torch nor OpenCV
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # the code documents related arguments together ("K1, K2: ...") and puts the types
              # in the signature
              warn_unknown_params: false
              warn_missing_types: false
            docstring_section_style: list
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2
            merge_init_into_class: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
