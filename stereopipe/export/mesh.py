"""Mesh files: PLY (binary by default, ASCII on request), OBJ, GLB, written atomically."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import open3d as o3d

from stereopipe.errors import InputError, StereopipeError
from stereopipe.export._suffix import suffix_of
from stereopipe.export.atomic import atomic_path
from stereopipe.export.glb import write_glb

MESH_SUFFIXES = (".ply", ".obj", ".glb")


def write_mesh(mesh: o3d.geometry.TriangleMesh, path: str | os.PathLike, ascii: bool = False) -> Path:
    """Write ``mesh`` to ``path``; the format follows the extension (.ply, .obj, .glb).

    Vertex colours and normals are written where the format holds them (PLY, OBJ, GLB). GLB is written
    by :func:`stereopipe.export.glb.write_glb` (Open3D's own GLB output does not load back).
    """
    suffix = suffix_of(path, MESH_SUFFIXES, "a mesh")
    if len(mesh.triangles) == 0:
        raise InputError(f"{path}: refusing to write a mesh without triangles")
    with atomic_path(path) as tmp:
        if suffix == ".glb":
            write_glb(
                tmp,
                np.asarray(mesh.vertices),
                np.asarray(mesh.triangles),
                np.asarray(mesh.vertex_normals) if mesh.has_vertex_normals() else None,
                np.asarray(mesh.vertex_colors) if mesh.has_vertex_colors() else None,
            )
            return Path(path)
        ok = o3d.io.write_triangle_mesh(
            str(tmp),
            mesh,
            write_ascii=ascii and suffix == ".ply",
            write_vertex_normals=True,
            write_vertex_colors=mesh.has_vertex_colors(),
        )
        if not ok:
            raise StereopipeError(f"{path}: Open3D could not write the mesh")
    return Path(path)


def read_mesh(path: str | os.PathLike) -> o3d.geometry.TriangleMesh:
    """Read a mesh written by :func:`write_mesh` (or any file Open3D reads)."""
    if not Path(path).is_file():
        raise InputError(f"{path}: no such file")
    return o3d.io.read_triangle_mesh(str(path))
