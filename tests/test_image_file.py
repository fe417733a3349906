"""Safe image reading: header sizes of every supported format, the pixel limit, FIFOs, odd file names."""

from __future__ import annotations

import os
import struct
import zlib

import cv2
import numpy as np
import pytest

from calib.errors import FileReadError as InputError
from calib.image_file import decode_image, header_size, read_file_bytes, read_image_file

FORMATS = [".png", ".jpg", ".bmp", ".tiff", ".webp", ".ppm", ".pgm"]


@pytest.mark.parametrize("ext", FORMATS)
@pytest.mark.parametrize("size", [(1, 1), (37, 5), (640, 481)])
def test_header_size_matches_what_opencv_wrote(ext: str, size: tuple[int, int]) -> None:
    w, h = size
    rng = np.random.default_rng(w * h)
    img = rng.integers(0, 256, (h, w, 1 if ext == ".pgm" else 3), dtype=np.uint8)
    ok, buf = cv2.imencode(ext, img)
    assert ok
    data = buf.tobytes()
    assert header_size(data) == (w, h)
    rgb = decode_image(data, f"x{ext}")
    assert rgb.shape == (h, w, 3) and rgb.dtype == np.uint8


def test_decode_gives_rgb_and_scales_16_bit() -> None:
    bgr = np.zeros((4, 6, 3), np.uint8)
    bgr[..., 0] = 255  # blue in OpenCV's order
    rgb = decode_image(cv2.imencode(".png", bgr)[1].tobytes(), "b.png")
    assert (rgb[..., 2] == 255).all() and (rgb[..., 0] == 0).all()
    deep = np.full((3, 3), 65535, np.uint16)
    out = decode_image(cv2.imencode(".png", deep)[1].tobytes(), "d.png")
    assert out.shape == (3, 3, 3) and (out == 255).all()


def _png_declaring(w: int, h: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)

    def chunk(kind: bytes, body: bytes) -> bytes:
        crc = struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)
        return struct.pack(">I", len(body)) + kind + body + crc

    idat = zlib.compress(b"\0" * 1000)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def test_header_only_bomb_is_refused_before_decoding(tmp_path) -> None:
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(_png_declaring(30000, 30000))
    with pytest.raises(InputError, match=r"30000x30000 = 900000000 pixels, more than the limit of 100000000"):
        read_image_file(bomb)
    # with the limit raised the bytes reach the decoder, which finds the data truncated
    with pytest.raises(InputError, match="cannot decode|decoded"):
        decode_image(_png_declaring(300, 200), bomb, max_pixels=10**9)


def test_fifo_is_refused_without_blocking(tmp_path) -> None:
    fifo = tmp_path / "left.png"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="FIFO"):
        read_image_file(fifo)


def test_device_and_folder_are_refused(tmp_path) -> None:
    with pytest.raises(InputError, match="device"):
        read_file_bytes("/dev/zero")
    with pytest.raises(InputError, match="is a directory"):
        read_image_file(tmp_path)
    with pytest.raises(InputError, match="no such file"):
        read_image_file(tmp_path / "missing.png")


def test_a_corrupt_png_is_said_once_without_opencvs_own_warning(capfd) -> None:
    """OpenCV printed '[ WARN:0@...] ... PNG input buffer is incomplete' on stderr before our one-line
    error; the decode now runs with OpenCV's log at ERROR level (and puts the level back)."""
    import cv2

    ok, buf = cv2.imencode(".png", np.zeros((20, 20, 3), np.uint8))
    data = bytearray(buf.tobytes())
    data[40] ^= 0xFF  # inside the compressed data: the header still parses
    level = cv2.utils.logging.getLogLevel()
    with pytest.raises(InputError, match="cannot decode the image"):
        decode_image(bytes(data), "bad.png")
    assert "WARN" not in capfd.readouterr().err
    assert cv2.utils.logging.getLogLevel() == level


def test_what_is_no_path_is_a_type_error_not_a_file_descriptor() -> None:
    """``os.stat(0)`` stats standard input: an int given for a path must not read a descriptor."""
    from calib.io import load_calibration
    from stereopipe.images import read_image

    for value in (0, 5, None, 3.5, ["left.png"]):
        with pytest.raises(TypeError, match=r"expected the path of an image file \(str or os.PathLike\), got"):
            read_image(value)  # type: ignore[arg-type]
        with pytest.raises(TypeError, match=r"expected the path of a calibration file"):
            load_calibration(value)  # type: ignore[arg-type]


def test_file_name_that_is_not_utf8(tmp_path) -> None:
    raw = os.fsencode(tmp_path) + b"/im\xff\xfe0.png"
    img = np.arange(60, dtype=np.uint8).reshape(4, 5, 3)
    with open(raw, "wb") as f:
        f.write(cv2.imencode(".png", img)[1].tobytes())
    name = os.fsdecode(raw)  # surrogate-escaped str, as argv gives it
    assert read_image_file(name).shape == (4, 5, 3)
    with pytest.raises(InputError) as err:
        read_image_file(name + ".missing")
    assert "\\udcff" in str(err.value) or "\\xff" in str(err.value)


@pytest.mark.parametrize("data", [b"", b"not an image", b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"BM12", b"II*\x00\x08"])
def test_garbage_gives_input_error(data: bytes) -> None:
    with pytest.raises(InputError):
        decode_image(data, "g.png")
