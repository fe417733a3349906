"""Reading input images and image sequences."""

from __future__ import annotations

import glob
import os
from pathlib import Path

import numpy as np

from stereopipe.errors import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".pnm", ".webp")


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image as H x W x 3 uint8 RGB.

    Grayscale images are replicated to three channels, an alpha channel is dropped and 16-bit
    images are scaled to 8 bits (value / 257).

    Raises:
        InputError: the file is missing, not an image, or empty.
    """
    import cv2

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected an image file")
    raw = cv2.imread(os.fspath(p), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.size == 0:
        raise InputError(f"{p}: cannot read as an image (unknown format or corrupt file)")
    if raw.dtype == np.uint16:
        raw = (raw.astype(np.uint32) // 257).astype(np.uint8)
    elif raw.dtype != np.uint8:
        raise InputError(f"{p}: unsupported pixel type {raw.dtype} (expected 8- or 16-bit)")
    if raw.ndim == 2:
        return np.repeat(raw[:, :, None], 3, axis=2)
    if raw.shape[2] == 4:
        raw = raw[:, :, :3]
    if raw.shape[2] == 1:
        return np.repeat(raw, 3, axis=2)
    return np.ascontiguousarray(raw[:, :, ::-1])


def write_image(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write an H x W x 3 uint8 RGB (or H x W) image; the format follows the suffix."""
    import cv2

    arr = rgb[:, :, ::-1] if rgb.ndim == 3 else rgb
    if not cv2.imwrite(os.fspath(path), np.ascontiguousarray(arr)):
        raise OSError(f"{path}: could not write image")


def expand_sequence(spec: str) -> list[Path]:
    """The image files a LEFT/RIGHT argument names: one file, a directory (sorted), or a glob."""
    p = Path(spec)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
        if not files:
            raise InputError(f"{p}: directory holds no images ({', '.join(IMAGE_SUFFIXES)})")
        return files
    if any(ch in spec for ch in "*?["):
        files = sorted(Path(f) for f in glob.glob(spec) if Path(f).is_file())
        if not files:
            raise InputError(f"{spec}: pattern matches no files")
        return files
    if not p.exists():
        raise InputError(f"{p}: no such file")
    return [p]


def pair_sequences(left: str, right: str) -> list[tuple[Path, Path]]:
    """Pair LEFT and RIGHT arguments (files, directories or globs) by sorted order.

    Raises:
        InputError: the two sides have different numbers of images.
    """
    lefts, rights = expand_sequence(left), expand_sequence(right)
    if len(lefts) != len(rights):
        raise InputError(
            f"LEFT names {len(lefts)} image(s) but RIGHT names {len(rights)}: a sequence needs the same number"
        )
    return list(zip(lefts, rights, strict=True))
