"""Rectification of the real OpenCV chessboard pairs: corresponding corners end up on the same row."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import data_path

from calib.chessboard import calibrate_stereo_chessboard
from calib.rectification import undistort_points
from stereopipe.rectify.stage import Rectifier

PATTERN = (9, 6)


@pytest.fixture(scope="module")
def calibrated():
    folder = data_path("calibration", "opencv_chessboard_9x6")
    left = sorted(folder.glob("left*.jpg"))
    right = [folder / p.name.replace("left", "right") for p in left]
    result = calibrate_stereo_chessboard(left, right, pattern_size=PATTERN)
    return result


def vertical_disparity(calib, geometry, corners_left, corners_right) -> np.ndarray:
    """|y_left - y_right| of every corner pair after rectifying the detected corners (pixels)."""
    dys = []
    for cl, cr in zip(corners_left, corners_right, strict=True):
        yl = undistort_points(cl, calib.K1, calib.D1, geometry.R1, geometry.P1)[:, 1]
        yr = undistort_points(cr, calib.K2, calib.D2, geometry.R2, geometry.P2)[:, 1]
        dys.append(np.abs(yl - yr))
    return np.concatenate(dys)


def detect(gray: np.ndarray) -> np.ndarray | None:
    found, corners = cv2.findChessboardCorners(gray, PATTERN, flags=cv2.CALIB_CB_ADAPTIVE_THRESH)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)
    return cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), criteria).reshape(-1, 2)


def same_order(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``b`` in the corner order of ``a`` (the detector may return a board rotated by 180 degrees)."""
    flipped = b[::-1]
    spread = np.std(a - b, axis=0).sum()
    return flipped if np.std(a - flipped, axis=0).sum() < spread else b


@pytest.mark.parametrize("alpha", [0.0, 1.0])
def test_detected_corners_are_row_aligned(calibrated, alpha: float) -> None:
    calib = calibrated.calibration
    geometry = Rectifier(alpha=alpha).geometry(calib)
    assert not geometry.vertical
    before = np.concatenate(
        [
            np.abs(cl[:, 1] - cr[:, 1])
            for cl, cr in zip(calibrated.corners_left, calibrated.corners_right, strict=True)
        ]
    )
    dy = vertical_disparity(calib, geometry, calibrated.corners_left, calibrated.corners_right)
    print(
        f"alpha={alpha}: {len(calibrated.used_pairs)} pairs, stereo RMS {calibrated.rms_stereo:.3f} px; "
        f"mean vertical disparity of the corners {before.mean():.2f} px before, {dy.mean():.3f} px after "
        f"rectification (max {dy.max():.3f})"
    )
    assert len(calibrated.used_pairs) >= 10
    assert dy.mean() < 0.5
    assert before.mean() > 4 * dy.mean()  # the raw pairs are not row aligned: rectification does the work


def test_rectified_images_redetected_are_row_aligned(calibrated) -> None:
    calib = calibrated.calibration
    rect = Rectifier(alpha=0.0, cache=False)  # counts computations: no maps from earlier runs
    dys, pairs = [], 0
    for lp, rp in calibrated.used_pairs:
        gl, gr = cv2.imread(lp, cv2.IMREAD_GRAYSCALE), cv2.imread(rp, cv2.IMREAD_GRAYSCALE)
        rl, rr, geometry = rect.rectify(gl, gr, calib)  # 2-D grey images go through as they are
        assert rl.shape == gl.shape and rl.dtype == np.uint8
        cl, cr = detect(rl), detect(rr)
        if cl is None or cr is None:
            continue
        cr = same_order(cl, cr)
        dys.append(np.abs(cl[:, 1] - cr[:, 1]))
        pairs += 1
    dy = np.concatenate(dys)
    print(
        f"re-detected on rectified images: {pairs}/{len(calibrated.used_pairs)} pairs, mean vertical "
        f"disparity {dy.mean():.3f} px (max {dy.max():.3f}); maps computed {rect.map_computations} time(s)"
    )
    assert pairs >= 8
    assert dy.mean() < 0.5
    assert rect.map_computations == 1
