"""PLY point clouds and meshes (binary little-endian by default, ASCII on request), written with numpy.

Vertices: ``x y z`` float32 (metres), ``nx ny nz`` float32 normals and ``red green blue`` uint8 when
present; faces: ``vertex_indices`` as a list of 3 int32 behind a uint8 count. float32 is what the
data holds: doubles would double the file for no information.
"""

from __future__ import annotations

import os

import numpy as np

from stereopipe.export._text import FLOAT, INT, write_rows

COMMENT = "stereopipe: metres, camera frame of the rectified first camera (x right, y down, z forward)"


def _vertex_table(points: np.ndarray, normals: np.ndarray | None, colors: np.ndarray | None):
    """(header lines, numpy structured dtype fields, columns) of the vertex element."""
    props, fields, columns = [], [], [points]
    for name in "xyz":
        props.append(f"property float {name}")
        fields.append((name, "<f4"))
    if normals is not None:
        columns.append(normals)
        for name in ("nx", "ny", "nz"):
            props.append(f"property float {name}")
            fields.append((name, "<f4"))
    if colors is not None:
        columns.append(colors)
        for name in ("red", "green", "blue"):
            props.append(f"property uchar {name}")
            fields.append((name, "u1"))
    return props, fields, columns


def write_ply(
    path: str | os.PathLike,
    points: np.ndarray,
    normals: np.ndarray | None = None,
    colors: np.ndarray | None = None,
    triangles: np.ndarray | None = None,
    ascii: bool = False,
) -> None:
    """Write N x 3 float32 ``points`` [, N x 3 float32 normals, N x 3 uint8 RGB, M x 3 int triangles]."""
    n = len(points)
    props, fields, columns = _vertex_table(points, normals, colors)
    lines = ["ply", f"format {'ascii' if ascii else 'binary_little_endian'} 1.0", f"comment {COMMENT}",
             f"element vertex {n}", *props]
    if triangles is not None:
        lines += [f"element face {len(triangles)}", "property list uchar int vertex_indices"]
    lines.append("end_header")
    with open(path, "wb") as fh:
        fh.write(("\n".join(lines) + "\n").encode("ascii"))
        if ascii:
            formats = [FLOAT] + [FLOAT] * (normals is not None) + [INT] * (colors is not None)
            write_rows(fh, columns, formats)
            if triangles is not None:
                write_rows(fh, [np.asarray(triangles)], [INT], prefix="3 ")
            return
        vertex = np.empty(n, dtype=np.dtype(fields))
        names = iter(f[0] for f in fields)
        for column in columns:
            for k in range(3):
                vertex[next(names)] = column[:, k]
        fh.write(vertex.tobytes())
        if triangles is not None:
            face = np.empty(len(triangles), dtype=np.dtype([("n", "u1"), ("v", "<i4", (3,))]))
            face["n"] = 3
            face["v"] = triangles
            fh.write(face.tobytes())
