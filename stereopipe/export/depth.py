"""Depth files: uint16 millimetre PNG (0 = invalid) and float32 ``.npy`` in metres (NaN = invalid)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from stereopipe.errors import InputError, StereopipeError
from stereopipe.export._suffix import suffix_of
from stereopipe.export.atomic import atomic_path

DEPTH_SUFFIXES = (".png", ".npy")


def encode_depth_png(depth: np.ndarray) -> np.ndarray:
    """uint16 ``round(Z · 1000)`` of H x W depth in metres; 0 where invalid, <= 0 or beyond 65.535 m."""
    z = np.asarray(depth, dtype=np.float64)
    mm = np.round(z * 1000.0)
    ok = np.isfinite(mm) & (mm >= 1) & (mm <= 65535)
    out = np.zeros(z.shape, dtype=np.uint16)
    out[ok] = mm[ok].astype(np.uint16)
    return out


def write_depth(depth: np.ndarray, path: str | os.PathLike) -> Path:
    """Write H x W depth in metres as a millimetre uint16 ``.png`` or a float32 ``.npy``."""
    suffix = suffix_of(path, DEPTH_SUFFIXES, "a depth map")
    z = np.asarray(depth, dtype=np.float32)
    if z.ndim != 2:
        raise InputError(f"{path}: depth must be H x W, got shape {z.shape}")
    with atomic_path(path) as tmp:
        if suffix == ".npy":
            np.save(tmp, z)
        elif not cv2.imwrite(str(tmp), encode_depth_png(z)):
            raise StereopipeError(f"{path}: OpenCV could not write the PNG")
    return Path(path)


def read_depth(path: str | os.PathLike) -> np.ndarray:
    """Read a depth map written by :func:`write_depth`: H x W float32 metres, NaN invalid."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{path}: no such file")
    suffix = suffix_of(p, DEPTH_SUFFIXES, "a depth map")
    if suffix == ".npy":
        z = np.load(p).astype(np.float32)
        if z.ndim != 2:
            raise InputError(f"{path}: expected a 2-D depth array, got shape {z.shape}")
        return z
    from calib.errors import FileReadError
    from calib.image_file import read_raw_image_file

    try:
        raw = read_raw_image_file(p)
    except FileReadError as exc:
        raise InputError(str(exc)) from None
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise InputError(f"{path}: expected a 1-channel uint16 millimetre depth PNG")
    z = raw.astype(np.float32) / 1000.0
    z[raw == 0] = np.nan
    return z
