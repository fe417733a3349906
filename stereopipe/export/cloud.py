"""Point-cloud files: PLY (binary float32 by default, ASCII on request), PCD, XYZ; written with numpy.

Every file is written atomically and reads back in Open3D (``open3d.io.read_point_cloud``) with the
same points, normals and colours (tests/test_formats.py). Writing needs no Open3D; reading does.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from stereopipe.cloud import PointCloud, as_point_cloud
from stereopipe.errors import InputError
from stereopipe.export._suffix import suffix_of
from stereopipe.export._text import FLOAT, write_rows
from stereopipe.export.atomic import atomic_path
from stereopipe.export.pcd import write_pcd
from stereopipe.export.ply import write_ply

CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz")
#: ``--cloud-format`` names
CLOUD_FORMATS = tuple(s[1:] for s in CLOUD_SUFFIXES)


def write_xyz(path: str | os.PathLike, points: np.ndarray) -> None:
    """Write N x 3 points as text, one ``x y z`` line each (metres, 9 significant digits)."""
    with open(path, "wb") as fh:
        write_rows(fh, [points], [FLOAT])


def write_cloud(cloud: PointCloud | Any, path: str | os.PathLike, ascii: bool = False) -> Path:
    """Write ``cloud`` to ``path``; the format follows the extension (.ply, .pcd, .xyz).

    Args:
        cloud: a :class:`~stereopipe.cloud.PointCloud` (or an ``open3d.geometry.PointCloud``).
        ascii: PLY and PCD as text instead of binary (XYZ is always text, x y z only).

    PLY and PCD keep colours (uint8) and normals; coordinates are float32.
    """
    suffix = suffix_of(path, CLOUD_SUFFIXES, "a point cloud")
    c = as_point_cloud(cloud)
    if len(c) == 0:
        raise InputError(f"{path}: refusing to write an empty point cloud")
    with atomic_path(path) as tmp:
        if suffix == ".ply":
            write_ply(tmp, c.points, c.normals, c.colors, ascii=ascii)
        elif suffix == ".pcd":
            write_pcd(tmp, c.points, c.normals, c.colors, ascii=ascii)
        else:
            write_xyz(tmp, c.points)
    return Path(path)


def read_cloud(path: str | os.PathLike) -> PointCloud:
    """Read a point cloud written by :func:`write_cloud` (or any file Open3D reads); imports Open3D."""
    import open3d as o3d

    if not Path(path).is_file():
        raise InputError(f"{path}: no such file")
    return PointCloud.from_open3d(o3d.io.read_point_cloud(str(path)))
