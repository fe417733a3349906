"""Reading input files safely: only regular files; for images, the size known from the header first.

A small hostile file can declare a huge image (a PNG of under 1 MB may declare 30000 x 30000 pixels, which
takes gigabytes to decode), a FIFO or a device given as an input blocks a plain ``open`` forever, and
OpenCV's ``imread`` cannot take every file name Python can (names that are not valid UTF-8). So an image is:

1. checked to be a regular file (:func:`check_regular_file`), before it is opened;
2. read into memory in Python, at most :data:`MAX_FILE_BYTES`;
3. sized from its header (:func:`header_size`, PNG, JPEG, BMP, TIFF, WebP, PNM) and refused when it holds
   more than ``max_pixels`` pixels (default :data:`DEFAULT_MAX_PIXELS`, raised by the caller, e.g.
   ``stereopipe process --max-pixels``);
4. decoded once, from memory, by ``cv2.imdecode``.

Every reader of images in the project goes through here: stereopipe's input pairs, the chessboard
calibration, cfpnet's datasets. Errors are :class:`calib.errors.FileReadError` (a ``ValueError``); each
package re-raises it as its own error type.
"""

from __future__ import annotations

import os
import stat
import struct
from pathlib import Path

import numpy as np

from calib.errors import FileReadError

DEFAULT_MAX_PIXELS = 100_000_000
"""Pixels (width x height) an input image may hold unless the caller allows more: 100 megapixels."""

MAX_FILE_BYTES = 1 << 31
"""Bytes an input image file may hold (2 GiB)."""

SUPPORTED = "PNG, JPEG, BMP, TIFF, WebP, PPM/PGM/PBM"


def require_path(path: object, what: str = "input") -> None:
    """Refuse what is not a path (``str``, ``bytes``, ``os.PathLike``): ``os.stat(5)`` would read file
    descriptor 5, and ``None`` gives a message about ``stat``.

    Raises:
        TypeError: naming what was expected and the value's type.
    """
    if not isinstance(path, str | bytes | os.PathLike):
        raise TypeError(f"expected the path of {what} file (str or os.PathLike), "
                        f"got {type(path).__name__} {path!r:.60}")


def check_regular_file(path: str | os.PathLike, what: str = "input") -> os.stat_result:
    """Stat ``path`` and refuse anything but an existing regular file (FIFOs, devices, sockets, folders).

    Raises:
        FileReadError: naming the path and what it is.
        TypeError: ``path`` is no path (:func:`require_path`).
    """
    require_path(path, what)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise FileReadError(f"{_show(path)}: no such file") from None
    except NotADirectoryError:
        raise FileReadError(f"{_show(path)}: no such file (a part of the path is not a folder)") from None
    except PermissionError:
        raise FileReadError(f"{_show(path)}: permission denied") from None
    except OSError as exc:
        raise FileReadError(f"{_show(path)}: cannot read ({exc.strerror or exc})") from None
    mode = st.st_mode
    if stat.S_ISDIR(mode):
        raise FileReadError(f"{_show(path)}: is a directory, expected {what} file")
    if not stat.S_ISREG(mode):
        kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or
                stat.S_ISBLK(mode) else "a socket" if stat.S_ISSOCK(mode) else "not a regular file")
        raise FileReadError(f"{_show(path)}: is {kind}, expected {what} file")
    return st


def read_file_bytes(path: str | os.PathLike, what: str = "input", limit: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes (see :func:`check_regular_file`).

    Raises:
        FileReadError: not a regular file, too large, unreadable.
    """
    st = check_regular_file(path, what)
    if st.st_size > limit:
        raise FileReadError(f"{_show(path)}: {st.st_size} bytes, more than the {limit} bytes {what} file may hold")
    try:
        # O_NONBLOCK: should the file have been swapped for a FIFO since the stat, the open does not block
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
                raise FileReadError(f"{_show(path)}: is not a regular file, expected {what} file")
            data = f.read(limit + 1)
    except PermissionError:
        raise FileReadError(f"{_show(path)}: permission denied") from None
    except OSError as exc:
        raise FileReadError(f"{_show(path)}: cannot read ({exc.strerror or exc})") from None
    if len(data) > limit:
        raise FileReadError(f"{_show(path)}: more than the {limit} bytes {what} file may hold")
    return data


def header_size_of(path: str | os.PathLike) -> tuple[int, int] | None:
    """``(width, height)`` from the header of an image file (its first 256 KiB), or None if the file is not
    a readable regular file or its header is not understood. Nothing is decoded."""
    try:
        check_regular_file(path)
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as f:
            head = f.read(256 << 10)
        return header_size(head)
    except (FileReadError, OSError):
        return None


def header_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` read from an image file's header, or None for a format not known here.

    Raises:
        FileReadError: a known format whose header is truncated or inconsistent.
    """
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return _png(data)
    if data[:2] == b"\xff\xd8":
        return _jpeg(data)
    if data[:2] == b"BM":
        return _bmp(data)
    if data[:4] in (b"II*\x00", b"MM\x00*"):
        return _tiff(data)
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return _webp(data)
    if len(data) >= 2 and data[0:1] == b"P" and data[1:2] in b"123456":
        return _pnm(data)
    return None


def decode_raw(data: bytes, source: str | os.PathLike, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """Decode an image file's bytes as stored (``cv2.IMREAD_UNCHANGED``: H x W or H x W x C, BGR order,
    uint8/uint16/float), after checking its size from the header against ``max_pixels``.

    Raises:
        FileReadError: unknown format, too many pixels, corrupt data.
    """
    import cv2

    try:
        size = header_size(data)
    except FileReadError as exc:
        raise FileReadError(f"{_show(source)}: {exc}") from None
    if size is None:
        raise FileReadError(f"{_show(source)}: not an image file of a supported format ({SUPPORTED})")
    w, h = size
    if w <= 0 or h <= 0:
        raise FileReadError(f"{_show(source)}: the header declares an empty image ({w}x{h})")
    if w * h > max_pixels:
        raise FileReadError(f"{_show(source)}: the header declares {w}x{h} = {w * h} pixels, more than the limit "
                            f"of {max_pixels} (raise it with --max-pixels if the image is genuine)")
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # the failure is said below, once
    try:
        raw = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    finally:
        cv2.utils.logging.setLogLevel(level)
    if raw is None or raw.size == 0:
        raise FileReadError(f"{_show(source)}: cannot decode the image (corrupt or truncated file)")
    if raw.shape[0] != h or raw.shape[1] != w:
        raise FileReadError(f"{_show(source)}: decoded {raw.shape[1]}x{raw.shape[0]} but the header says {w}x{h}")
    return raw


def to_rgb8(raw: np.ndarray, source: str | os.PathLike) -> np.ndarray:
    """A decoded image (:func:`decode_raw`) as H x W x 3 uint8 RGB: grayscale replicated to three channels,
    alpha dropped, 16-bit scaled to 8 bits (value // 257).

    Raises:
        FileReadError: a pixel type other than 8 or 16 bits.
    """
    if raw.dtype == np.uint16:
        raw = (raw.astype(np.uint32) // 257).astype(np.uint8)
    if raw.dtype != np.uint8:
        raise FileReadError(f"{_show(source)}: unsupported pixel type {raw.dtype} (expected 8- or 16-bit)")
    if raw.ndim == 2:
        return np.repeat(raw[:, :, None], 3, axis=2)
    if raw.shape[2] == 1:
        return np.repeat(raw, 3, axis=2)
    return np.ascontiguousarray(raw[:, :, 2::-1])


def decode_image(data: bytes, source: str | os.PathLike, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """Decode an image file's bytes to H x W x 3 uint8 RGB (:func:`decode_raw`, then :func:`to_rgb8`)."""
    return to_rgb8(decode_raw(data, source, max_pixels), source)


def read_image_file(path: str | os.PathLike, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """Read an image file as H x W x 3 uint8 RGB (steps in the module docstring)."""
    return decode_image(read_file_bytes(path, "an image"), path, max_pixels)


def read_raw_image_file(path: str | os.PathLike, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """Read an image file as stored (:func:`decode_raw`): for 16-bit disparity/depth PNGs and masks."""
    return decode_raw(read_file_bytes(path, "an image"), path, max_pixels)


def _show(path: str | os.PathLike) -> str:
    """A path for a message; bytes that are not valid UTF-8 are shown escaped, never raised on."""
    text = os.fsdecode(path) if isinstance(path, bytes) else str(Path(path)) if isinstance(path, os.PathLike) \
        else str(path)
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def _need(data: bytes, n: int, fmt: str) -> None:
    if len(data) < n:
        raise FileReadError(f"truncated {fmt} header ({len(data)} bytes)")


def _png(data: bytes) -> tuple[int, int]:
    _need(data, 24, "PNG")
    if data[12:16] != b"IHDR":
        raise FileReadError("PNG without an IHDR header chunk")
    w, h = struct.unpack(">II", data[16:24])
    return int(w), int(h)


_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg(data: bytes) -> tuple[int, int]:
    i, n = 2, len(data)
    while i < n:
        if data[i] != 0xFF:
            raise FileReadError("JPEG: corrupt marker sequence before the frame header")
        while i < n and data[i] == 0xFF:  # fill bytes
            i += 1
        if i >= n:
            break
        marker = data[i]
        i += 1
        if marker in (0x01, *range(0xD0, 0xD8)):  # standalone markers
            continue
        if marker in (0xD9, 0xDA):  # end of image / start of scan before any frame header
            break
        _need(data, i + 2, "JPEG")
        length = struct.unpack(">H", data[i:i + 2])[0]
        if length < 2:
            raise FileReadError("JPEG: segment length below 2")
        if marker in _SOF:
            _need(data, i + 7, "JPEG")
            h, w = struct.unpack(">HH", data[i + 3:i + 7])
            return int(w), int(h)
        i += length
    raise FileReadError("JPEG without a frame header (SOF)")


def _bmp(data: bytes) -> tuple[int, int]:
    _need(data, 26, "BMP")
    dib = struct.unpack("<I", data[14:18])[0]
    if dib == 12:
        w, h = struct.unpack("<HH", data[18:22])
    else:
        w, h = struct.unpack("<ii", data[18:26])
    return abs(int(w)), abs(int(h))


def _tiff(data: bytes) -> tuple[int, int]:
    end = "<" if data[:2] == b"II" else ">"
    _need(data, 8, "TIFF")
    off = struct.unpack(end + "I", data[4:8])[0]
    _need(data, off + 2, "TIFF")
    count = struct.unpack(end + "H", data[off:off + 2])[0]
    dims: dict[int, int] = {}
    for k in range(count):
        e = off + 2 + 12 * k
        _need(data, e + 12, "TIFF")
        tag, typ = struct.unpack(end + "HH", data[e:e + 4])
        if tag in (256, 257):
            if typ == 3:
                dims[tag] = struct.unpack(end + "H", data[e + 8:e + 10])[0]
            elif typ == 4:
                dims[tag] = struct.unpack(end + "I", data[e + 8:e + 12])[0]
            else:
                raise FileReadError(f"TIFF: unexpected type {typ} of the image size tags")
    if 256 not in dims or 257 not in dims:
        raise FileReadError("TIFF without ImageWidth/ImageLength tags")
    return int(dims[256]), int(dims[257])


def _webp(data: bytes) -> tuple[int, int]:
    _need(data, 30, "WebP")
    chunk = data[12:16]
    if chunk == b"VP8 ":
        w, h = struct.unpack("<HH", data[26:30])
        return int(w & 0x3FFF), int(h & 0x3FFF)
    if chunk == b"VP8L":
        bits = struct.unpack("<I", data[21:25])[0]
        return int((bits & 0x3FFF) + 1), int(((bits >> 14) & 0x3FFF) + 1)
    if chunk == b"VP8X":
        w = int.from_bytes(data[24:27], "little") + 1
        h = int.from_bytes(data[27:30], "little") + 1
        return w, h
    raise FileReadError(f"WebP with an unknown first chunk {chunk!r}")


def _pnm(data: bytes) -> tuple[int, int]:
    tokens: list[int] = []
    i, n = 2, min(len(data), 4096)
    while len(tokens) < 2 and i < n:
        c = data[i:i + 1]
        if c == b"#":
            while i < n and data[i:i + 1] not in (b"\n", b"\r"):
                i += 1
        elif c.isdigit():
            j = i
            while j < n and data[j:j + 1].isdigit():
                j += 1
            tokens.append(int(data[i:j]))
            i = j
            continue
        elif not c.isspace():
            raise FileReadError("PNM: unexpected character in the header")
        i += 1
    if len(tokens) < 2:
        raise FileReadError("PNM: truncated header")
    return tokens[0], tokens[1]
