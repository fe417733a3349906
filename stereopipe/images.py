"""Reading input images and image sequences."""

from __future__ import annotations

import glob
import os
from pathlib import Path

import numpy as np

from calib.errors import FileReadError
from calib.image_file import DEFAULT_MAX_PIXELS, read_image_file
from stereopipe.errors import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".pnm", ".webp")


def read_image(path: str | os.PathLike, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """Read an image as H x W x 3 uint8 RGB, safely (:mod:`calib.image_file`).

    Only regular files are read (a FIFO or device is refused, not read forever), any file name works
    (the bytes are read in Python and decoded from memory), and the size is checked from the header
    before decoding: more than ``max_pixels`` pixels (default 100 megapixels) is refused. Grayscale
    images are replicated to three channels, an alpha channel is dropped and 16-bit images are scaled
    to 8 bits (value // 257), the decoding the datasets use too.

    Raises:
        InputError: naming the file and the problem.
    """
    try:
        return read_image_file(path, max_pixels)
    except FileReadError as exc:
        raise InputError(str(exc)) from None


def expand_sequence(spec: str, side: str | None = None) -> list[Path]:
    """The image files a LEFT/RIGHT argument names: one file, a directory (sorted), or a glob.

    ``side`` ("left"/"right"): in a directory holding both sides, keep the names containing it.
    """
    p = Path(spec)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
        if side is not None:
            files = [f for f in files if side in f.name.lower()]
        if not files:
            what = f"{side} images" if side else "images"
            raise InputError(f"{p}: directory holds no {what} ({', '.join(IMAGE_SUFFIXES)})")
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
