"""Image files (rectified views, previews): RGB arrays written with OpenCV (which wants BGR)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from stereopipe.errors import InputError, StereopipeError
from stereopipe.export._suffix import suffix_of
from stereopipe.export.atomic import atomic_path
from stereopipe.images import read_image

__all__ = ["IMAGE_SUFFIXES", "read_image", "write_image"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def write_image(image: np.ndarray, path: str | os.PathLike) -> Path:
    """Write an H x W x 3 uint8 RGB (or H x W grey) image; the format follows the extension."""
    suffix_of(path, IMAGE_SUFFIXES, "an image")
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise InputError(f"{path}: expected H x W x 3 uint8 RGB or H x W uint8, got {img.dtype} {img.shape}")
    bgr = img if img.ndim == 2 else np.ascontiguousarray(img[..., ::-1])
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), bgr):
            raise StereopipeError(f"{path}: OpenCV could not write the image")
    return Path(path)
