"""Helpers shared by the calibration readers: checked arrays, text parsing, rectified rigs."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib.errors import CalibrationError
from calib.model import StereoCalibration, q_from_projections


@dataclass
class ReadOptions:
    """Reader options that are not in every file.

    Attributes:
        image_size: (width, height) to use when the file does not say (e.g. the images' size).
        units: length unit of the file's translations when the file does not say ("mm", "m", ...).
        square_size: for board-based files in units of squares: the square side in ``units``.
        cameras: KITTI camera pair, "02/03" (colour, default) or "00/01" (grey).
        kitti_raw: KITTI calib_cam_to_cam.txt: the unrectified cameras instead of the rectified ones.
    """

    image_size: tuple[int, int] | None = None
    units: str | None = None
    square_size: float | None = None
    cameras: str | None = None
    kitti_raw: bool = False


#: Bytes a calibration file may hold: real ones are a few kilobytes (a KITTI calib_cam_to_cam.txt 5 KB, a
#: Kalibr camchain 2 KB); YAML parses at about 1 s per MB, so 4 MiB bounds a hostile file to seconds.
MAX_CALIBRATION_BYTES = 4 << 20


def read_text(path: Path) -> str:
    """The file's text (a regular file of at most :data:`MAX_CALIBRATION_BYTES`, UTF-8); anything else
    raises :class:`CalibrationError`."""
    from calib.errors import FileReadError
    from calib.image_file import read_file_bytes

    try:
        data = read_file_bytes(path, "a calibration", limit=MAX_CALIBRATION_BYTES)
    except FileReadError as exc:
        raise CalibrationError(str(exc)) from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CalibrationError(
            "not a text file (binary data); unknown calibration format", str(path)
        ) from exc


def as_array(
    value, path: str, field: str, shape: tuple[int, ...] | None = None, sizes: tuple[int, ...] | None = None
) -> np.ndarray:
    """``value`` as a float64 array of ``shape`` (or a flat vector of one of ``sizes``).

    Raises :class:`CalibrationError` naming ``path`` and ``field`` for missing, non-numeric,
    wrongly shaped or non-finite values.
    """
    if value is None:
        raise CalibrationError("missing", path, field)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"expected numbers, got {value!r:.60}", path, field) from exc
    if shape is not None:
        if arr.size != int(np.prod(shape)):
            raise CalibrationError(
                f"expected {'x'.join(map(str, shape))} values, got shape {arr.shape}", path, field
            )
        arr = arr.reshape(shape)
    if sizes is not None:
        arr = arr.reshape(-1)
        if arr.size not in sizes:
            raise CalibrationError(
                f"expected {' or '.join(map(str, sizes))} values, got {arr.size}", path, field
            )
    if not np.all(np.isfinite(arr)):
        raise CalibrationError("contains NaN or infinite values", path, field)
    return arr


def check_rotation(R: np.ndarray, path: str, field: str, tol: float = 1e-5) -> np.ndarray:
    """``R`` if it is a proper rotation (R R^T = I, det = +1), else :class:`CalibrationError`."""
    if not np.allclose(R @ R.T, np.eye(3), atol=tol) or abs(np.linalg.det(R) - 1) > tol:
        raise CalibrationError("not a proper rotation (R R^T = I, det R = +1 expected)", path, field)
    return R


def size_or_error(file_size: tuple[int, int] | None, options: ReadOptions, path: str) -> tuple[int, int]:
    """The image size from the file, else from the options, else a clear :class:`CalibrationError`."""
    size = file_size if file_size is not None else options.image_size
    if size is None:
        raise CalibrationError(
            "the file does not give the image size; pass image_size=(width, height) "
            "(the CLI uses the images' size, or --image-size WxH)",
            path,
            "image_size",
        )
    if any(abs(float(v) - round(float(v))) > 1e-6 for v in size):
        shown = " x ".join(f"{float(v):g}" for v in size)
        raise CalibrationError(f"image size must be whole numbers of pixels, got {shown}", path, "image_size")
    w, h = (int(round(float(v))) for v in size)
    if w <= 0 or h <= 0:
        raise CalibrationError(f"image size must be positive, got {w}x{h}", path, "image_size")
    return (w, h)


def rectified_rig(
    K1: np.ndarray,
    K2: np.ndarray,
    baseline_m: float,
    image_size: tuple[int, int],
    path: str,
    field: str,
    **kw,
) -> StereoCalibration:
    """A rig whose images are already rectified (horizontal, no distortion).

    ``R = I``, ``T = (-B, 0, 0)`` (right camera at +x), ``P1 = K1 [I | 0]``, ``P2 = K2 [I | (-fx B, 0, 0)]``
    and ``Q`` from them; K2 keeps its own cx (``doffs = cx2 - cx1``).
    """
    if not np.isfinite(baseline_m) or baseline_m <= 0:
        raise CalibrationError(f"baseline must be > 0, got {baseline_m}", path, field)
    P1 = np.hstack([K1, np.zeros((3, 1))])
    P2 = np.hstack([K2, np.array([[-K2[0, 0] * baseline_m], [0.0], [0.0]])])
    return build(
        path,
        K1=K1,
        D1=np.zeros(5),
        K2=K2,
        D2=np.zeros(5),
        R=np.eye(3),
        T=np.array([-baseline_m, 0.0, 0.0]),
        image_size=image_size,
        R1=np.eye(3),
        R2=np.eye(3),
        P1=P1,
        P2=P2,
        Q=q_from_projections(P1, P2),
        **kw,
    )


def build(path: str, **fields) -> StereoCalibration:
    """Construct a :class:`StereoCalibration`, re-raising its validation errors with the file name."""
    try:
        return StereoCalibration(source=path, **fields)
    except CalibrationError as exc:
        if exc.path:
            raise
        raise CalibrationError(
            str(exc).split(": ", 1)[-1] if exc.field else str(exc), path, exc.field
        ) from None
