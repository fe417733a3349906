"""PCD point clouds (PCL's format, version 0.7), binary by default or ASCII, written with numpy.

Fields ``x y z`` (float32 metres), ``normal_x normal_y normal_z`` (float32) and ``rgb`` (uint32
``0x00RRGGBB``, as Open3D writes it) when present; one unorganised row (``HEIGHT 1``).
"""

from __future__ import annotations

import os

import numpy as np

from stereopipe.export._text import FLOAT, INT, write_rows


def write_pcd(
    path: str | os.PathLike,
    points: np.ndarray,
    normals: np.ndarray | None = None,
    colors: np.ndarray | None = None,
    ascii: bool = False,
) -> None:
    """Write N x 3 float32 ``points`` [, N x 3 float32 normals, N x 3 uint8 RGB] as a .pcd file."""
    n = len(points)
    names, fields, columns = ["x", "y", "z"], [("x", "<f4"), ("y", "<f4"), ("z", "<f4")], [points]
    if normals is not None:
        names += ["normal_x", "normal_y", "normal_z"]
        fields += [(k, "<f4") for k in ("normal_x", "normal_y", "normal_z")]
        columns.append(normals)
    rgb = None
    if colors is not None:
        c = np.asarray(colors, dtype=np.uint32)
        rgb = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
        names.append("rgb")
        fields.append(("rgb", "<u4"))
    k = len(names)
    header = [
        "# .PCD v0.7 - Point Cloud Data file format (stereopipe: metres, OpenCV camera frame)",
        "VERSION 0.7",
        "FIELDS " + " ".join(names),
        "SIZE " + " ".join(["4"] * k),
        "TYPE " + " ".join(["F"] * (k - (rgb is not None)) + ["U"] * (rgb is not None)),
        "COUNT " + " ".join(["1"] * k),
        f"WIDTH {n}",
        "HEIGHT 1",
        "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {n}",
        f"DATA {'ascii' if ascii else 'binary'}",
    ]
    with open(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        if ascii:
            cols = columns + ([rgb] if rgb is not None else [])
            write_rows(fh, cols, [FLOAT] * len(columns) + [INT] * (rgb is not None))
            return
        table = np.empty(n, dtype=np.dtype(fields))
        for i, column in enumerate(columns):
            for k in range(3):
                table[names[3 * i + k]] = column[:, k]
        if rgb is not None:
            table["rgb"] = rgb
        fh.write(table.tobytes())
