"""Stereo calibration from chessboard image pairs (OpenCV corner detection and calibration).

Example:
    >>> from calib.chessboard import calibrate_stereo_chessboard
    >>> res = calibrate_stereo_chessboard(sorted(glob("left*.jpg")), sorted(glob("right*.jpg")),
    ...                                   pattern_size=(9, 6), square_size=0.025, units="m")
    >>> res.rms_stereo, res.calibration.baseline   # pixels, metres
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from calib.errors import CalibrationError
from calib.model import StereoCalibration
from calib.units import SQUARES, metres_per_unit, normalize_units

#: ``winSize`` of ``cv2.cornerSubPix`` as OpenCV's ``stereo_calib`` sample passes it, (11, 11).
#: (OpenCV treats it as a half size: the search window is 2*11+1 = 23 pixels wide.)
SUBPIX_WINDOW = (11, 11)
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)
_STEREO_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-6)
MIN_PAIRS = 3


@dataclass
class ChessboardCalibrationResult:
    """What :func:`calibrate_stereo_chessboard` found.

    Attributes:
        calibration: the rig; ``T`` in metres, or in squares when ``units == "squares"``.
        rms_stereo: RMS reprojection error of the joint stereo refinement, pixels.
        rms_left, rms_right: RMS reprojection error of each camera's own calibration, pixels.
        per_pair_rms: (N, 2) RMS error of each used pair in the stereo refinement (left, right), pixels.
        used_pairs: (left_path, right_path) of the N pairs whose boards were found in both images.
        skipped_pairs: (left_path, right_path, reason) of the pairs left out.
        corners_left, corners_right: per used pair, the (P, 2) float32 sub-pixel corners in the
            original (distorted) images, P = cols * rows, in the same board order in both images.
        object_points: (P, 3) float32 board corners in squares (z = 0), same order as the corners.
        image_size: (width, height) of the images, pixels.
        pattern_size: (cols, rows) inner corners.
        square_size, units: the square side and its unit as given.
        flags: the ``cv2.stereoCalibrate`` flags used.
    """

    calibration: StereoCalibration
    rms_stereo: float
    rms_left: float
    rms_right: float
    per_pair_rms: np.ndarray
    used_pairs: list[tuple[str, str]]
    skipped_pairs: list[tuple[str, str, str]]
    corners_left: list[np.ndarray]
    corners_right: list[np.ndarray]
    object_points: np.ndarray
    image_size: tuple[int, int]
    pattern_size: tuple[int, int]
    square_size: float
    units: str
    flags: int
    extra: dict = field(default_factory=dict)


def board_points(pattern_size: tuple[int, int]) -> np.ndarray:
    """(cols*rows, 3) float32 inner-corner coordinates in squares, row-major as OpenCV returns them."""
    cols, rows = pattern_size
    pts = np.zeros((cols * rows, 3), np.float32)
    pts[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2)
    return pts


def find_chessboard(
    image: np.ndarray, pattern_size: tuple[int, int], subpix_window: tuple[int, int] = SUBPIX_WINDOW
) -> np.ndarray | None:
    """Sub-pixel inner corners (P, 2) float32 of a chessboard in an 8-bit image, or None if not found.

    ``cv2.findChessboardCorners`` (adaptive threshold, normalised image) then ``cv2.cornerSubPix``
    with ``winSize = subpix_window``.
    """
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, tuple(pattern_size), flags=flags)
    if not found or corners is None:
        return None
    corners = cv2.cornerSubPix(gray, corners, tuple(subpix_window), (-1, -1), _SUBPIX_CRITERIA)
    return corners.reshape(-1, 2).astype(np.float32)


def _read_gray(path: str) -> np.ndarray | None:
    """H x W uint8 grey, or None for a file that is not a readable image (reported as unusable)."""
    from calib.errors import FileReadError
    from calib.image_file import read_image_file

    try:
        return cv2.cvtColor(read_image_file(path), cv2.COLOR_RGB2GRAY)
    except FileReadError:
        return None


def calibrate_stereo_chessboard(
    left_paths: Sequence[str | os.PathLike],
    right_paths: Sequence[str | os.PathLike],
    pattern_size: tuple[int, int] = (9, 6),
    square_size: float = 1.0,
    units: str = SQUARES,
    rational_model: bool = False,
    fix_intrinsic: bool = False,
    subpix_window: tuple[int, int] = SUBPIX_WINDOW,
    progress: Callable[[int, int], None] | None = None,
) -> ChessboardCalibrationResult:
    """Calibrate a stereo rig from chessboard image pairs.

    Each camera is first calibrated alone (``cv2.calibrateCamera``, 5 distortion coefficients, or 8
    with ``rational_model``); ``cv2.stereoCalibrate`` then refines both cameras and their relative pose
    jointly (``CALIB_USE_INTRINSIC_GUESS``), or only the pose with ``fix_intrinsic``.

    Args:
        left_paths, right_paths: image files, paired in order (same length).
        pattern_size: inner corners (cols, rows), e.g. (9, 6).
        square_size: side of one square, in ``units``.
        units: ``"squares"`` (no metric scale: T is in squares, ``square_size`` must be 1) or a length
            unit (``"m"``, ``"mm"``, ``"cm"``, ...); T is then stored in metres.
        rational_model: use OpenCV's 8-coefficient rational distortion model.
        fix_intrinsic: keep each camera's own intrinsics and estimate only R, T.
        subpix_window: ``winSize`` for ``cv2.cornerSubPix`` (default (11, 11), as OpenCV's sample).
        progress: called as ``progress(done, total)`` before each pair's board detection and at the end.

    Returns:
        :class:`ChessboardCalibrationResult` with the calibration, RMS errors, the used and skipped
        pairs and the detected corners of every used pair.

    Raises:
        CalibrationError: different numbers of left and right images, images of different sizes,
            bad pattern or square size, or fewer than 3 pairs with the board found in both images.
    """
    left = [os.fspath(p) for p in left_paths]
    right = [os.fspath(p) for p in right_paths]
    if len(left) != len(right):
        raise CalibrationError(f"{len(left)} left images but {len(right)} right images; they must pair up")
    if not left:
        raise CalibrationError("no calibration images given")
    cols, rows = (int(v) for v in pattern_size)
    if cols < 2 or rows < 2:
        raise CalibrationError(
            f"pattern size must be at least 2x2 inner corners, got {pattern_size}", field="pattern_size"
        )
    units_n = normalize_units(units, field="units")
    if not (np.isfinite(square_size) and square_size > 0):
        raise CalibrationError(f"square size must be > 0, got {square_size}", field="square_size")
    if units_n == SQUARES:
        if square_size != 1.0:
            raise CalibrationError(
                f"square size {square_size} given without a length unit; pass units='m' (or 'mm', ...)",
                field="units",
            )
        scale = 1.0
    else:
        scale = float(square_size) * metres_per_unit(units_n)

    image_size: tuple[int, int] | None = None
    size_from = ""
    used: list[tuple[str, str]] = []
    skipped: list[tuple[str, str, str]] = []
    corners_l: list[np.ndarray] = []
    corners_r: list[np.ndarray] = []
    for index, (lp, rp) in enumerate(zip(left, right, strict=True)):
        if progress is not None:
            progress(index, len(left))
        imgs = []
        reason = ""
        for p in (lp, rp):
            img = _read_gray(p)
            if img is None:
                reason = f"cannot read image {p}"
                break
            size = (img.shape[1], img.shape[0])
            if image_size is None:
                image_size, size_from = size, p
            elif size != image_size:
                raise CalibrationError(
                    f"image is {size[0]}x{size[1]} but {size_from} is {image_size[0]}x{image_size[1]}; "
                    "all calibration images must have the same size",
                    p,
                )
            imgs.append(img)
        if not reason:
            found = [find_chessboard(img, (cols, rows), subpix_window) for img in imgs]
            missing = [p for p, c in zip((lp, rp), found, strict=True) if c is None]
            if missing:
                reason = f"no {cols}x{rows} chessboard found in {', '.join(missing)}"
        if reason:
            skipped.append((lp, rp, reason))
            continue
        cl, cr = found
        # boards with a 180-degree symmetry (both counts even or both odd) can be reported from
        # opposite corners in the two images; put the right corners in the left image's order
        if np.dot(cl[-1] - cl[0], cr[-1] - cr[0]) < 0:
            cr = np.ascontiguousarray(cr[::-1])
        used.append((lp, rp))
        corners_l.append(cl)
        corners_r.append(cr)
    if progress is not None:
        progress(len(left), len(left))

    if len(used) < MIN_PAIRS:
        why = "; ".join(r for _, _, r in skipped[:5])
        raise CalibrationError(
            f"the board was found in only {len(used)} of {len(left)} pairs (at least {MIN_PAIRS} needed)"
            + (f": {why}" if why else "")
        )
    assert image_size is not None
    obj = board_points((cols, rows))
    objs = [obj] * len(used)
    cam_flags = cv2.CALIB_RATIONAL_MODEL if rational_model else 0
    rms_l, K1, D1, _, _ = cv2.calibrateCamera(objs, corners_l, image_size, None, None, flags=cam_flags)
    rms_r, K2, D2, _, _ = cv2.calibrateCamera(objs, corners_r, image_size, None, None, flags=cam_flags)
    flags = cam_flags | (cv2.CALIB_FIX_INTRINSIC if fix_intrinsic else cv2.CALIB_USE_INTRINSIC_GUESS)
    out = cv2.stereoCalibrateExtended(
        objs,
        corners_l,
        corners_r,
        K1,
        D1,
        K2,
        D2,
        image_size,
        None,
        None,
        flags=flags,
        criteria=_STEREO_CRITERIA,
    )
    rms, K1, D1, K2, D2, R, T = out[:7]
    per_view = np.asarray(out[11], dtype=np.float64).reshape(-1, 2)
    calib = StereoCalibration(
        K1=K1,
        D1=D1.ravel(),
        K2=K2,
        D2=D2.ravel(),
        R=R,
        T=T.ravel() * scale,
        image_size=image_size,
        source_units=units_n,
        source=f"chessboard calibration ({len(used)} pairs, {cols}x{rows}, square {square_size} {units_n})",
        extra={
            "rms_stereo": float(rms),
            "rms_left": float(rms_l),
            "rms_right": float(rms_r),
            "pattern_size": [cols, rows],
            "square_size": float(square_size),
            "pairs_used": len(used),
        },
    )
    return ChessboardCalibrationResult(
        calibration=calib,
        rms_stereo=float(rms),
        rms_left=float(rms_l),
        rms_right=float(rms_r),
        per_pair_rms=per_view,
        used_pairs=used,
        skipped_pairs=skipped,
        corners_left=corners_l,
        corners_right=corners_r,
        object_points=obj,
        image_size=image_size,
        pattern_size=(cols, rows),
        square_size=float(square_size),
        units=units_n,
        flags=int(flags),
    )
