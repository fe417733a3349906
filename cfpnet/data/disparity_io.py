"""Disparity file formats: PFM, KITTI uint16 PNG, Middlebury scaled integer PNG/PGM.

All readers return H x W float32 disparity in pixels with NaN where unknown.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from cfpnet.errors import DatasetError

PathLike = str | os.PathLike


def read_pfm(path: PathLike) -> np.ndarray:
    """Read a PFM file (``Pf`` grey or ``PF`` colour) as float32, top row first.

    The scale field's sign gives the byte order (negative = little-endian); its magnitude is
    ignored, as Middlebury and SceneFlow prescribe (OpenCV divides by it, which is wrong for
    MiddEval3 files). Infinite values (Middlebury's "unknown") become NaN.

    Returns:
        H x W (``Pf``) or H x W x 3 (``PF``) float32 array.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            header = fh.readline(16).strip()
            if header not in (b"Pf", b"PF"):
                raise DatasetError(f"{path}: not a PFM file (header {header[:8]!r}, expected 'Pf' or 'PF')")
            dims = fh.readline(256)
            while dims and (dims.strip().startswith(b"#") or not dims.strip()):
                dims = fh.readline(256)
            m = re.match(rb"^\s*(\d+)\s+(\d+)\s*$", dims)
            if not m:
                raise DatasetError(f"{path}: bad PFM size line {dims[:40]!r}")
            width, height = int(m.group(1)), int(m.group(2))
            scale = float(fh.readline(64).strip())
            if not math.isfinite(scale) or scale == 0:
                raise DatasetError(f"{path}: bad PFM scale {scale} (expected a finite non-zero number)")
            data = fh.read()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read ({exc.strerror})") from exc
    except ValueError as exc:
        raise DatasetError(f"{path}: bad PFM scale line") from exc
    channels = 3 if header == b"PF" else 1
    dtype = "<f4" if scale < 0 else ">f4"
    count = width * height * channels
    if len(data) < count * 4:
        raise DatasetError(f"{path}: truncated PFM ({len(data)} bytes of data, {count * 4} expected)")
    arr = np.frombuffer(data, dtype=dtype, count=count).astype(np.float32)
    arr = arr.reshape((height, width, channels) if channels == 3 else (height, width))
    arr = np.ascontiguousarray(np.flipud(arr))
    arr[~np.isfinite(arr)] = np.nan
    return arr


def write_pfm(path: PathLike, disparity: np.ndarray) -> None:
    """Write H x W (or H x W x 3) float32 as little-endian PFM, rows bottom-to-top, NaN as +inf.

    Middlebury and SceneFlow use +inf for unknown disparity; this writer follows that.
    """
    arr = np.asarray(disparity, dtype=np.float32)
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] != 3):
        raise ValueError(f"expected H x W or H x W x 3, got shape {arr.shape}")
    arr = np.where(np.isnan(arr), np.float32(np.inf), arr)
    header = b"PF\n" if arr.ndim == 3 else b"Pf\n"
    h, w = arr.shape[:2]
    with open(path, "wb") as fh:
        fh.write(header + f"{w} {h}\n".encode() + b"-1.0\n")
        fh.write(np.ascontiguousarray(np.flipud(arr)).astype("<f4").tobytes())


def read_raw(path: PathLike) -> np.ndarray:
    """An image file's pixels as stored (uint8/uint16, H x W or H x W x C), read safely: regular files
    only, size checked from the header before decoding (:mod:`calib.image_file`)."""
    from calib.errors import FileReadError
    from calib.image_file import read_raw_image_file

    try:
        return read_raw_image_file(path)
    except FileReadError as exc:
        raise DatasetError(str(exc)) from None


def read_kitti_png(path: PathLike) -> np.ndarray:
    """Read a KITTI disparity PNG: uint16 value / 256, 0 = no ground truth (returned as NaN)."""
    return _kitti_from_raw(read_raw(path), path)


def _kitti_from_raw(raw: np.ndarray, path: PathLike) -> np.ndarray:
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DatasetError(f"{path}: KITTI disparity must be a 1-channel uint16 PNG, got {raw.dtype} {raw.shape}")
    disp = raw.astype(np.float32) / 256.0
    disp[raw == 0] = np.nan
    return disp


def encode_kitti_png(disparity: np.ndarray) -> np.ndarray:
    """KITTI encoding of H x W float disparity: uint16 ``round(d * 256)``, 0 where invalid or <= 0."""
    d = np.asarray(disparity, dtype=np.float64)
    valid = np.isfinite(d) & (d > 0)
    out = np.zeros(d.shape, dtype=np.uint16)
    out[valid] = np.clip(np.round(d[valid] * 256.0), 1, 65535).astype(np.uint16)
    return out


def write_kitti_png(path: PathLike, disparity: np.ndarray) -> None:
    """Write H x W disparity as a KITTI uint16 PNG (see :func:`encode_kitti_png`)."""
    import cv2

    if not cv2.imwrite(os.fspath(path), encode_kitti_png(disparity)):
        raise OSError(f"{path}: could not write PNG")


def read_scaled_png(path: PathLike, scale: float) -> np.ndarray:
    """Read a Middlebury 2001/2003/2005-2006 integer disparity image: value / scale, 0 = unknown.

    Multi-channel files (tsukuba's groundtruth.png has 3 identical channels) use channel 0.
    """
    return _scaled_from_raw(read_raw(path), scale)


def _scaled_from_raw(raw: np.ndarray, scale: float) -> np.ndarray:
    if raw.ndim == 3:
        raw = raw[..., 0]
    disp = raw.astype(np.float32) / float(scale)
    disp[raw == 0] = np.nan
    return disp


def read_npy(path: PathLike) -> np.ndarray:
    """A float ``.npy`` array as float32, its header checked against the file size before any allocation
    (a few bytes cannot declare a huge array), no pickles.

    Raises:
        DatasetError: not a .npy file, a non-numeric or object dtype, data shorter than the header says.
    """
    fmt = np.lib.format
    try:
        with open(path, "rb") as fh:
            version = fmt.read_magic(fh)
            shape, fortran, dtype = (fmt.read_array_header_1_0(fh) if version == (1, 0)
                                     else fmt.read_array_header_2_0(fh))
            offset = fh.tell()
            size = os.fstat(fh.fileno()).st_size
            if dtype.hasobject or dtype.kind not in "fiub":
                raise DatasetError(f"{path}: .npy of dtype {dtype}, expected a numeric array")
            if any(int(n) < 0 for n in shape):
                raise DatasetError(f"{path}: the .npy header declares a negative shape {shape}")
            need = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
            if need > size - offset:
                raise DatasetError(f"{path}: the .npy header declares {shape} {dtype} ({need} bytes) but the "
                                   f"file holds {size - offset}")
            arr = np.fromfile(fh, dtype=dtype, count=int(np.prod(shape)))
    except (ValueError, OSError, EOFError) as exc:
        raise DatasetError(f"{path}: not a readable .npy array ({exc})") from None
    return arr.reshape(shape, order="F" if fortran else "C").astype(np.float32)


def read_disparity(path: PathLike, scale: float | None = None) -> np.ndarray:
    """Read disparity from any supported file: ``.pfm``; ``.png`` uint16 (KITTI); 8-bit PNG/PGM with
    ``scale`` (Middlebury); ``.npy`` float arrays (NaN or <= 0 invalid)."""
    from calib.errors import FileReadError
    from calib.image_file import check_regular_file

    path = Path(path)
    try:
        check_regular_file(path, "a disparity")
    except FileReadError as exc:
        raise DatasetError(str(exc)) from None
    suffix = path.suffix.lower()
    if suffix == ".pfm":
        d = read_pfm(path)
        return d if d.ndim == 2 else d[..., 0]
    if suffix == ".npy":
        d = read_npy(path)
        if d.ndim != 2:
            raise DatasetError(f"{path}: expected a 2-D disparity array, got shape {d.shape}")
        d[~np.isfinite(d) | (d <= 0)] = np.nan
        return d
    if suffix in (".png", ".pgm", ".ppm"):
        raw = read_raw(path)
        if raw.dtype == np.uint16:
            return _kitti_from_raw(raw, path)
        if scale is None:
            raise DatasetError(f"{path}: 8-bit disparity image needs its scale (e.g. Middlebury 2003: 4)")
        return _scaled_from_raw(raw, scale)
    raise DatasetError(f"{path}: unknown disparity format '{suffix}' (expected .pfm, .png, .pgm or .npy)")
