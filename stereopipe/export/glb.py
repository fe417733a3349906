"""A minimal binary glTF 2.0 (``.glb``) mesh writer: one mesh, one primitive, a single BIN chunk.

Open3D 0.20's own GLB output embeds its buffer as a base64 data URI in the JSON chunk, which its
own (assimp) reader and other viewers reject, so stereopipe writes GLB itself: POSITION, NORMAL and
COLOR_0 (float32 VEC3) vertex attributes and uint32 triangle indices, per the glTF 2.0 spec.

**Axes.** glTF is y up, +z toward the viewer, in metres; stereopipe's geometry is in the OpenCV
camera frame (x right, y down, z forward). :func:`write_glb` therefore writes positions and normals
as ``(x, -y, -z)``: a 180° rotation about x, so the triangles keep their winding and a viewer shows
the scene upright, seen from the camera. Negate y and z again to get camera coordinates back.
"""

from __future__ import annotations

import json
import os
import struct

import numpy as np

_FLOAT, _UINT = 5126, 5125  # glTF componentType codes
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def _pad4(data: bytes, fill: bytes = b"\x00") -> bytes:
    return data + fill * (-len(data) % 4)


def write_glb(
    path: str | os.PathLike,
    vertices: np.ndarray,
    triangles: np.ndarray,
    normals: np.ndarray | None = None,
    colors: np.ndarray | None = None,
    from_camera_frame: bool = True,
) -> None:
    """Write N x 3 ``vertices`` (metres), M x 3 ``triangles`` (indices) and optional N x 3 normals and RGB.

    Args:
        colors: N x 3 uint8, or float in [0, 1].
        from_camera_frame: the inputs are in the OpenCV camera frame: write ``(x, -y, -z)`` (glTF's
            y-up frame, see the module docstring). False: write them as they are.
    """
    flip = np.array([1.0, -1.0, -1.0], np.float32) if from_camera_frame else np.ones(3, np.float32)
    blobs: list[bytes] = []
    views: list[dict] = []
    accessors: list[dict] = []
    offset = 0

    def add(array: np.ndarray, kind: str, component: int, target: int, minmax: bool = False) -> int:
        nonlocal offset
        data = np.ascontiguousarray(array).tobytes()
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(data), "target": target})
        acc = {
            "bufferView": len(views) - 1,
            "componentType": component,
            "count": int(array.shape[0]),
            "type": kind,
        }
        if minmax:
            acc["min"] = array.min(axis=0).astype(float).tolist()
            acc["max"] = array.max(axis=0).astype(float).tolist()
        accessors.append(acc)
        padded = _pad4(data)
        blobs.append(padded)
        offset += len(padded)
        return len(accessors) - 1

    v = np.asarray(vertices, dtype=np.float32).reshape(-1, 3) * flip
    t = np.asarray(triangles, dtype=np.uint32).reshape(-1)
    indices = add(t, "SCALAR", _UINT, _ELEMENT_ARRAY_BUFFER)
    attributes = {"POSITION": add(v, "VEC3", _FLOAT, _ARRAY_BUFFER, minmax=True)}
    if normals is not None and len(normals) == len(v):
        attributes["NORMAL"] = add(np.asarray(normals, np.float32) * flip, "VEC3", _FLOAT, _ARRAY_BUFFER)
    if colors is not None and len(colors) == len(v):
        col = np.asarray(colors)
        col = col.astype(np.float32) / 255.0 if col.dtype == np.uint8 else np.clip(col.astype(np.float32), 0, 1)
        attributes["COLOR_0"] = add(col, "VEC3", _FLOAT, _ARRAY_BUFFER)
    gltf = {
        "asset": {"version": "2.0", "generator": "stereopipe", "extras": {
            "units": "metres",
            "axes": "glTF y up; camera frame (OpenCV: x right, y down, z forward) = (x, -y, -z)"
            if from_camera_frame else "as given"}},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": attributes, "indices": indices, "mode": 4}]}],
        "buffers": [{"byteLength": offset}],
        "bufferViews": views,
        "accessors": accessors,
    }
    json_chunk = _pad4(json.dumps(gltf, separators=(",", ":")).encode(), b" ")
    bin_chunk = b"".join(blobs)
    total = 12 + 8 + len(json_chunk) + 8 + len(bin_chunk)
    with open(path, "wb") as fh:
        fh.write(struct.pack("<4sII", b"glTF", 2, total))
        fh.write(struct.pack("<I4s", len(json_chunk), b"JSON") + json_chunk)
        fh.write(struct.pack("<I4s", len(bin_chunk), b"BIN\x00") + bin_chunk)
