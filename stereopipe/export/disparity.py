"""Disparity files: PFM (float32, NaN as +inf) and KITTI uint16 PNG (round(d·256), 0 invalid)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from cfpnet.data.disparity_io import encode_kitti_png, write_pfm
from stereopipe.errors import InputError, StereopipeError
from stereopipe.export._suffix import suffix_of
from stereopipe.export.atomic import atomic_path

DISPARITY_SUFFIXES = (".pfm", ".png")


def write_disparity(disparity: np.ndarray, path: str | os.PathLike) -> Path:
    """Write H x W disparity (px, NaN invalid) as ``.pfm`` or KITTI ``.png``.

    Read back with ``cfpnet.data.disparity_io.read_disparity``. KITTI PNG holds 0 .. 255.996 px in
    1/256 px steps; larger disparities saturate.
    """
    suffix = suffix_of(path, DISPARITY_SUFFIXES, "a disparity map")
    d = np.asarray(disparity, dtype=np.float32)
    if d.ndim != 2:
        raise InputError(f"{path}: disparity must be H x W, got shape {d.shape}")
    with atomic_path(path) as tmp:
        if suffix == ".pfm":
            write_pfm(tmp, d)
        elif not cv2.imwrite(str(tmp), encode_kitti_png(d)):
            raise StereopipeError(f"{path}: OpenCV could not write the PNG")
    return Path(path)
