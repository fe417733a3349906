"""Decoding ``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage`` messages to H x W x 3 uint8 RGB.

The same rules as :func:`stereopipe.images.read_image`: grey is replicated to three channels, alpha is
dropped, 16-bit values are scaled to 8 bits (``value // 257``). Raw images honour ``step`` (row padding)
and ``is_bigendian``; Bayer mosaics are demosaiced (OpenCV, bilinear). Compressed images (JPEG, PNG) are
decoded from memory after their header size is checked (:mod:`calib.image_file`). The functions take any
object with the messages' fields (rosbags' classes, ROS 1 or 2), so this module does not import rosbags.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from calib.errors import FileReadError
from calib.image_file import DEFAULT_MAX_PIXELS, decode_image
from stereopipe.errors import InputError

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
IMAGE_TYPES = (IMAGE, COMPRESSED)

#: raw encoding -> (channels, bytes per channel, channel order); order "" is grey, "bayer_xxxx" a mosaic
_ENCODINGS: dict[str, tuple[int, int, str]] = {
    "mono8": (1, 1, ""), "8uc1": (1, 1, ""), "mono16": (1, 2, ""), "16uc1": (1, 2, ""),
    "rgb8": (3, 1, "rgb"), "bgr8": (3, 1, "bgr"), "8uc3": (3, 1, "bgr"),
    "rgba8": (4, 1, "rgba"), "bgra8": (4, 1, "bgra"), "8uc4": (4, 1, "bgra"),
    "rgb16": (3, 2, "rgb"), "bgr16": (3, 2, "bgr"), "16uc3": (3, 2, "bgr"),
    "rgba16": (4, 2, "rgba"), "bgra16": (4, 2, "bgra"), "16uc4": (4, 2, "bgra"),
    **{f"bayer_{p}{b}": (1, b // 8, f"bayer_{p}") for p in ("rggb", "bggr", "gbrg", "grbg") for b in (8, 16)},
}
SUPPORTED_ENCODINGS = ("mono8", "mono16", "rgb8", "bgr8", "rgba8", "bgra8", "rgb16", "bgr16", "rgba16", "bgra16",
                       "8UC1", "8UC3", "8UC4", "16UC1", "16UC3", "16UC4", "bayer_rggb8", "bayer_bggr8",
                       "bayer_gbrg8", "bayer_grbg8", "bayer_*16")

#: Bayer pattern (first row starts with) -> OpenCV conversion code name to RGB (OpenCV names a pattern by the
#: second row's second and third pixels)
_BAYER_TO_RGB = {"bayer_rggb": "COLOR_BayerBG2RGB", "bayer_bggr": "COLOR_BayerRG2RGB",
                 "bayer_gbrg": "COLOR_BayerGR2RGB", "bayer_grbg": "COLOR_BayerGB2RGB"}


def message_to_rgb(msg: Any, msgtype: str, where: str, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """An Image or CompressedImage message as H x W x 3 uint8 RGB.

    Args:
        msgtype: ``sensor_msgs/msg/Image`` or ``sensor_msgs/msg/CompressedImage``.
        where: the message in words (``bag:topic @ stamp``), for errors.

    Raises:
        InputError: unsupported encoding or format, inconsistent size/step/data, corrupt compressed data,
            more than ``max_pixels`` pixels.
    """
    if msgtype == COMPRESSED:
        return compressed_to_rgb(msg, where, max_pixels)
    if msgtype == IMAGE:
        return raw_image_to_rgb(msg, where, max_pixels)
    raise InputError(f"{where}: message type {msgtype} is not an image (expected {' or '.join(IMAGE_TYPES)})")


def compressed_to_rgb(msg: Any, where: str, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """A ``sensor_msgs/CompressedImage`` (JPEG, PNG, any format of :mod:`calib.image_file`) as RGB."""
    fmt = str(getattr(msg, "format", "") or "")
    if "compresseddepth" in fmt.lower().replace(" ", ""):
        raise InputError(f"{where}: format {fmt!r} is a compressed depth image, not a camera image")
    data = np.asarray(msg.data, dtype=np.uint8).tobytes()
    try:
        return decode_image(data, where, max_pixels)
    except FileReadError as exc:
        raise InputError(f"{exc} (CompressedImage format {fmt!r})") from None


def raw_image_to_rgb(msg: Any, where: str, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """A ``sensor_msgs/Image`` as RGB (encodings: :data:`SUPPORTED_ENCODINGS`)."""
    encoding = str(msg.encoding or "")
    spec = _ENCODINGS.get(encoding.lower())
    if spec is None:
        raise InputError(f"{where}: image encoding {encoding!r} is not supported "
                         f"(supported: {', '.join(SUPPORTED_ENCODINGS)})")
    channels, nbytes, order = spec
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        raise InputError(f"{where}: empty image ({w}x{h})")
    if w * h > max_pixels:
        raise InputError(f"{where}: {w}x{h} = {w * h} pixels, more than the limit of {max_pixels} "
                         "(raise it with --max-pixels if the image is genuine)")
    row = w * channels * nbytes
    if step < row:
        raise InputError(f"{where}: step {step} is less than width x pixel size = {row} bytes ({encoding})")
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    need = step * (h - 1) + row  # the last row's padding may be left out
    if data.size < need:
        raise InputError(f"{where}: {data.size} bytes of data, expected {step} x {h} = {step * h} "
                         f"({w}x{h} {encoding}, step {step}): truncated or inconsistent message")
    if data.size < step * h:
        data = np.concatenate([data, np.zeros(step * h - data.size, np.uint8)])
    rows = data[: step * h].reshape(h, step)[:, :row]
    if nbytes == 2:
        big = bool(getattr(msg, "is_bigendian", 0))
        dtype = np.dtype(">u2" if big else "<u2")
        pixels = np.ascontiguousarray(rows).view(dtype).astype(np.uint16)
        pixels = (pixels.astype(np.uint32) // 257).astype(np.uint8)
    else:
        pixels = rows
    img = pixels.reshape(h, w, channels)
    if order.startswith("bayer_"):
        import cv2

        return cv2.cvtColor(np.ascontiguousarray(img[:, :, 0]), getattr(cv2, _BAYER_TO_RGB[order]))
    if order == "":
        return np.ascontiguousarray(np.repeat(img, 3, axis=2))
    if order.startswith("rgb"):
        return np.ascontiguousarray(img[:, :, :3])
    return np.ascontiguousarray(img[:, :, 2::-1])


__all__ = ["COMPRESSED", "IMAGE", "IMAGE_TYPES", "SUPPORTED_ENCODINGS", "message_to_rgb"]
