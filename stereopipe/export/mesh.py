"""Mesh files: PLY (binary float32 by default, ASCII on request), OBJ, GLB; written with numpy.

Every file is written atomically and reads back in Open3D (``open3d.io.read_triangle_mesh``) with the
same vertices, triangles, normals and colours, except GLB, whose coordinates are glTF's y-up frame:
the camera frame with y and z negated (:mod:`stereopipe.export.glb`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from stereopipe.cloud import TriangleMesh, as_triangle_mesh
from stereopipe.errors import InputError
from stereopipe.export._suffix import suffix_of
from stereopipe.export.atomic import atomic_path
from stereopipe.export.glb import write_glb
from stereopipe.export.obj import write_obj
from stereopipe.export.ply import write_ply

MESH_SUFFIXES = (".ply", ".obj", ".glb")
#: ``--mesh-format`` names
MESH_FORMATS = tuple(s[1:] for s in MESH_SUFFIXES)


def write_mesh(mesh: TriangleMesh | Any, path: str | os.PathLike, ascii: bool = False) -> Path:
    """Write ``mesh`` to ``path``; the format follows the extension (.ply, .obj, .glb).

    Args:
        mesh: a :class:`~stereopipe.cloud.TriangleMesh` (or an ``open3d.geometry.TriangleMesh``).
        ascii: PLY as text instead of binary (OBJ is always text, GLB always binary).

    Vertex colours and normals are written where the mesh has them. GLB is y up (glTF's axes): the
    camera frame's y and z are negated.
    """
    suffix = suffix_of(path, MESH_SUFFIXES, "a mesh")
    m = as_triangle_mesh(mesh)
    if len(m.triangles) == 0:
        raise InputError(f"{path}: refusing to write a mesh without triangles")
    with atomic_path(path) as tmp:
        if suffix == ".ply":
            write_ply(tmp, m.vertices, m.normals, m.colors, m.triangles, ascii=ascii)
        elif suffix == ".obj":
            write_obj(tmp, m.vertices, m.triangles, m.normals, m.colors)
        else:
            write_glb(tmp, m.vertices, m.triangles, m.normals, m.colors)
    return Path(path)


def read_mesh(path: str | os.PathLike) -> TriangleMesh:
    """Read a mesh written by :func:`write_mesh` (or any file Open3D reads); imports Open3D.

    A GLB is returned as stored, in glTF's y-up axes.
    """
    import open3d as o3d

    if not Path(path).is_file():
        raise InputError(f"{path}: no such file")
    return TriangleMesh.from_open3d(o3d.io.read_triangle_mesh(str(path)))
