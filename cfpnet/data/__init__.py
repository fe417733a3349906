"""Datasets, disparity file formats, synthetic scenes and augmentation for training and evaluation.

- :mod:`cfpnet.data.disparity_io`: PFM, KITTI PNG, Middlebury scaled PNG readers/writers.
- :mod:`cfpnet.data.datasets`: one torch ``Dataset`` per benchmark family, one sample convention
  (see :mod:`cfpnet.data.datasets.base`), and :func:`~cfpnet.data.datasets.stereo_collate`.
- :mod:`cfpnet.data.detect`: recognise a folder's layout and open it (``open_datasets(paths)``).
- :mod:`cfpnet.data.synthetic`: procedural scenes with exact ground truth (``SyntheticStereo``).
- :mod:`cfpnet.data.augment`: crops, asymmetric colour jitter, right-view occlusions.
"""
