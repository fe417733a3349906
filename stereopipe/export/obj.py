"""Wavefront OBJ meshes (text), written with numpy.

``v x y z r g b`` (metres; the vertex colour as three floats in [0, 1], the extension that
tinyobjloader, Open3D, MeshLab and Blender read), ``vn`` vertex normals and ``f a//a b//b c//c``
faces (1-based; the normal index equals the vertex index).
"""

from __future__ import annotations

import os

import numpy as np

from stereopipe.export._text import FLOAT, INT, write_rows

#: a colour channel in [0, 1]: 6 decimals read back as the same uint8 (rounded after x 255)
_COLOR = "%.6f"


def write_obj(
    path: str | os.PathLike,
    vertices: np.ndarray,
    triangles: np.ndarray,
    normals: np.ndarray | None = None,
    colors: np.ndarray | None = None,
) -> None:
    """Write N x 3 float32 ``vertices``, M x 3 ``triangles`` [, N x 3 float32 normals, N x 3 uint8 RGB]."""
    with open(path, "wb") as fh:
        fh.write(b"# stereopipe mesh: metres, OpenCV camera frame (x right, y down, z forward)\n")
        if colors is not None:
            write_rows(fh, [vertices, np.asarray(colors) / 255.0], [FLOAT, _COLOR], prefix="v ")
        else:
            write_rows(fh, [vertices], [FLOAT], prefix="v ")
        t = np.asarray(triangles, dtype=np.int64) + 1
        if normals is not None:
            write_rows(fh, [normals], [FLOAT], prefix="vn ")
            write_rows(fh, [np.repeat(t, 2, axis=1)], [INT], line="f %d//%d %d//%d %d//%d")
        else:
            write_rows(fh, [t], [INT], prefix="f ")
