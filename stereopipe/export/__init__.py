"""Writers for every output stereopipe produces, chosen by file extension, all written atomically.

| what | extensions | function |
| --- | --- | --- |
| point cloud | .ply (binary float32; ``ascii=True`` for text), .pcd, .xyz | :func:`write_cloud` |
| mesh | .ply, .obj, .glb (glTF, y up) | :func:`write_mesh` |
| disparity (px) | .pfm (float32), .png (KITTI round(d·256), 0 invalid) | :func:`write_disparity` |
| depth (m, NaN invalid) | .png (uint16 millimetres, 0 invalid), .npy (float32) | :func:`write_depth` |
| images (RGB uint8) | .png, .jpg, ... | :func:`write_image` |
| disparity preview | .png, .jpg, ... | :func:`write_disparity_preview` |
| rectified geometry | OpenCV .yml, ROS camera_info .yaml, Open3D intrinsic .json | :mod:`stereopipe.export.geometry` |

Clouds and meshes (:mod:`stereopipe.cloud`, or Open3D's) are written with numpy (:mod:`.ply`,
:mod:`.pcd`, :mod:`.obj`, :mod:`.glb`): importing or writing needs no Open3D; the readers
(:func:`read_cloud`, :func:`read_mesh`) use it. An unsupported extension raises
:class:`stereopipe.errors.ConfigError` naming the file and the extensions that work.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from stereopipe.export.atomic import atomic_path
from stereopipe.export.cloud import CLOUD_SUFFIXES, read_cloud, write_cloud
from stereopipe.export.depth import DEPTH_SUFFIXES, encode_depth_png, read_depth, write_depth
from stereopipe.export.disparity import DISPARITY_SUFFIXES, write_disparity
from stereopipe.export.images import IMAGE_SUFFIXES, read_image, write_image
from stereopipe.export.mesh import MESH_SUFFIXES, read_mesh, write_mesh


def write_disparity_preview(
    disparity: np.ndarray,
    path: str | os.PathLike,
    max_disparity: float | None = None,
    colormap: str = "turbo",
) -> Path:
    """Write a colour-mapped preview of H x W disparity (invalid black) as an image file."""
    from stereopipe.preview import colorize_disparity

    return write_image(colorize_disparity(disparity, max_disparity, colormap), path)


__all__ = [
    "CLOUD_SUFFIXES",
    "DEPTH_SUFFIXES",
    "DISPARITY_SUFFIXES",
    "IMAGE_SUFFIXES",
    "MESH_SUFFIXES",
    "atomic_path",
    "encode_depth_png",
    "read_cloud",
    "read_depth",
    "read_image",
    "read_mesh",
    "write_cloud",
    "write_depth",
    "write_disparity",
    "write_disparity_preview",
    "write_image",
    "write_mesh",
]
