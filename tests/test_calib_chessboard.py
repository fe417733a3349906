"""Stereo chessboard calibration on OpenCV's real 9x6 sample pairs (``calibration/`` of the real data)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import data_path

from calib.chessboard import calibrate_stereo_chessboard, find_chessboard
from calib.errors import CalibrationError

PUBLISHED_T_NORM = 3.34  # squares, README of that folder (OpenCV stereo_calib output)



def _pairs() -> tuple[list[Path], list[Path]]:
    folder = data_path("calibration", "opencv_chessboard_9x6")
    left = sorted(folder.glob("left*.jpg"))
    right = sorted(folder.glob("right*.jpg"))
    return left, right


@pytest.fixture(scope="module")
def result():
    left, right = _pairs()
    return calibrate_stereo_chessboard(left, right, pattern_size=(9, 6))


def test_board_found_in_every_pair_opencv_finds(result):
    left, right = _pairs()
    assert len(left) == len(right) == 13
    # the pairs OpenCV's own detector finds the board in (checked independently here)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    expected = [
        (str(lp), str(rp))
        for lp, rp in zip(left, right, strict=True)
        if all(cv2.findChessboardCorners(cv2.imread(str(p), 0), (9, 6), flags=flags)[0] for p in (lp, rp))
    ]
    assert len(expected) == 13
    assert result.used_pairs == expected
    assert result.skipped_pairs == []


def test_rms_and_baseline_match_published(result):
    assert result.rms_stereo < 1.0
    assert result.rms_left < 1.0 and result.rms_right < 1.0
    t = result.calibration.T
    assert abs(np.linalg.norm(t) - PUBLISHED_T_NORM) / PUBLISHED_T_NORM < 0.02
    assert t[0] < 0  # right camera to the right of the left one (X_r = R X_l + T)
    assert result.calibration.source_units == "squares"
    assert result.per_pair_rms.shape == (13, 2)
    assert np.median(result.per_pair_rms) < 1.0
    # per-pair RMS is consistent with the overall RMS (mean of squares over both cameras)
    assert np.sqrt(np.mean(result.per_pair_rms**2)) == pytest.approx(result.rms_stereo, rel=1e-3)


def test_corners_returned_for_rectification_check(result):
    assert len(result.corners_left) == len(result.corners_right) == len(result.used_pairs)
    for cl, cr in zip(result.corners_left, result.corners_right, strict=True):
        assert cl.shape == cr.shape == (54, 2) and cl.dtype == np.float32
    assert result.object_points.shape == (54, 3)
    # corners reproject through the calibration: project pair 0's board with solvePnP's pose
    c = result.calibration
    ok, rvec, tvec = cv2.solvePnP(result.object_points, result.corners_left[0], c.K1, c.D1)
    proj, _ = cv2.projectPoints(result.object_points, rvec, tvec, c.K1, c.D1)
    assert ok and np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - result.corners_left[0]) ** 2, 1))) < 1.0
    # the same board pose seen by the right camera through R, T lands on the right corners
    R_board = cv2.Rodrigues(rvec)[0]
    rvec_r = cv2.Rodrigues(c.R @ R_board)[0]
    tvec_r = c.R @ tvec.ravel() + c.T
    proj_r, _ = cv2.projectPoints(result.object_points, rvec_r, tvec_r, c.K2, c.D2)
    err_r = np.sqrt(np.mean(np.sum((proj_r.reshape(-1, 2) - result.corners_right[0]) ** 2, 1)))
    assert err_r < 2.0


def test_metric_units_scale_translation_only():
    left, right = _pairs()
    sq = calibrate_stereo_chessboard(left[:5], right[:5])
    mm = calibrate_stereo_chessboard(left[:5], right[:5], square_size=25.0, units="mm")
    np.testing.assert_allclose(mm.calibration.T, sq.calibration.T * 0.025, rtol=1e-12)
    np.testing.assert_array_equal(mm.calibration.K1, sq.calibration.K1)
    assert mm.calibration.source_units == "mm"
    assert mm.rms_stereo == sq.rms_stereo


def test_pair_without_board_is_skipped_with_reason(tmp_path):
    left, right = _pairs()
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    res = calibrate_stereo_chessboard(left[:4] + [blank], right[:4] + [right[4]])
    assert len(res.used_pairs) == 4
    assert len(res.skipped_pairs) == 1 and str(blank) in res.skipped_pairs[0][2]
    assert find_chessboard(cv2.imread(str(blank), 0), (9, 6)) is None


def test_bad_inputs_raise_calibration_error(tmp_path):
    left, right = _pairs()
    with pytest.raises(CalibrationError, match="pair up"):
        calibrate_stereo_chessboard(left[:3], right[:2])
    with pytest.raises(CalibrationError, match="unit"):
        calibrate_stereo_chessboard(left[:3], right[:3], square_size=0.025)
    with pytest.raises(CalibrationError, match="found in only"):
        calibrate_stereo_chessboard(left[:3], right[:3], pattern_size=(7, 7))
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((240, 320), np.uint8))
    with pytest.raises(CalibrationError, match="same size"):
        calibrate_stereo_chessboard(left[:3], [right[0], small, right[2]])
