"""Point-cloud files: PLY (binary by default, ASCII on request), PCD, XYZ, written atomically."""

from __future__ import annotations

import os
from pathlib import Path

import open3d as o3d

from stereopipe.errors import InputError, StereopipeError
from stereopipe.export._suffix import suffix_of
from stereopipe.export.atomic import atomic_path

CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz")


def write_cloud(cloud: o3d.geometry.PointCloud, path: str | os.PathLike, ascii: bool = False) -> Path:
    """Write ``cloud`` to ``path``; the format follows the extension (.ply, .pcd, .xyz).

    PLY and PCD keep colours and normals and are binary unless ``ascii``; XYZ is text with x y z only.
    """
    suffix_of(path, CLOUD_SUFFIXES, "a point cloud")
    if len(cloud.points) == 0:
        raise InputError(f"{path}: refusing to write an empty point cloud")
    with atomic_path(path) as tmp:
        if not o3d.io.write_point_cloud(str(tmp), cloud, write_ascii=ascii):
            raise StereopipeError(f"{path}: Open3D could not write the point cloud")
    return Path(path)


def read_cloud(path: str | os.PathLike) -> o3d.geometry.PointCloud:
    """Read a point cloud written by :func:`write_cloud` (or any file Open3D reads)."""
    if not Path(path).is_file():
        raise InputError(f"{path}: no such file")
    return o3d.io.read_point_cloud(str(path))
