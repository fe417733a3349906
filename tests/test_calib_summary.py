"""rig_summary: focal, baseline, rotation, rectified field of view and depth range on real calibrations."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from conftest import data_path

from calib.errors import CalibrationError
from calib.io import load_calibration
from calib.model import StereoCalibration
from calib.summary import depth_range, rig_summary


def test_summary_middlebury_rectified():
    calib = load_calibration(data_path("middlebury2014_q", "Motorcycle", "calib.txt"))
    s = rig_summary(calib, disparity_range=(7, 65))  # vmin, vmax of the file
    f, B, doffs = 999.421, 0.193001, 326.96 - 294.182
    assert s["baseline"] == pytest.approx(B, rel=1e-12) and s["units"] == "m" and s["is_rectified"]
    assert s["rectified"]["focal_px"] == f and s["rectified"]["doffs_px"] == pytest.approx(doffs, rel=1e-12)
    assert s["depth_range"]["z_min"] == pytest.approx(f * B / (65 + doffs), rel=1e-12)
    assert s["depth_range"]["z_max"] == pytest.approx(f * B / (7 + doffs), rel=1e-12)
    hfov = math.degrees(math.atan(294.682 / f) + math.atan((741 - 0.5 - 294.182) / f))
    assert s["rectified"]["hfov_deg"] == pytest.approx(hfov, rel=1e-12)
    assert s["rotation_deg"] == 0.0


def test_summary_real_opencv_pair_matches_published():
    calib = load_calibration(data_path("calibration", "opencv_chessboard_9x6"), image_size=(640, 480))
    s = rig_summary(calib)
    assert s["units"] == "squares" and not s["metric"]
    assert s["rotation_deg"] == pytest.approx(0.78, abs=0.01)  # README: R is a 0.78 degree rotation
    # the file's P1 (README: rectified focal 439.65) is OpenCV's alpha = 1; the summary reports what
    # process computes, alpha = 0 by default
    assert rig_summary(calib, alpha=1.0)["rectified"]["focal_px"] == pytest.approx(439.65, abs=0.01)
    assert calib.P1[0, 0] == pytest.approx(439.65, abs=0.01)
    ref = cv2.stereoRectify(
        calib.K1, calib.D1, calib.K2, calib.D2, (640, 480), calib.R, calib.T.reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=0,
    )
    assert s["rectified"]["focal_px"] == pytest.approx(ref[2][0, 0], rel=1e-9)
    assert s["left"]["fx"] == pytest.approx(533.99, abs=0.01)
    assert "depth_range" not in s  # no ndisp, no range given


def test_summary_unrectified_rig_is_rectified_with_alpha_0():
    R = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))[0]
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    calib = StereoCalibration(
        K1=K,
        D1=np.zeros(5),
        K2=K,
        D2=np.zeros(5),
        R=R,
        T=np.array([-0.1, 0.002, 0.001]),
        image_size=(640, 480),
    )
    s = rig_summary(calib, (1, 64))
    assert s["rectified"]["method"] == "Bouguet (alpha=0)"
    assert s["rotation_deg"] == pytest.approx(math.degrees(np.linalg.norm([0.01, -0.02, 0.005])), rel=1e-9)
    f = s["rectified"]["focal_px"]
    assert s["depth_range"]["z_min"] == pytest.approx(f * calib.baseline / 64, rel=1e-9)
    assert 40 < s["rectified"]["hfov_deg"] < 60 and not s["rectified"]["vertical"]
    vert = StereoCalibration(
        K1=K,
        D1=np.zeros(5),
        K2=K,
        D2=np.zeros(5),
        R=np.eye(3),
        T=np.array([0, -0.1, 0]),
        image_size=(640, 480),
    )
    assert rig_summary(vert)["rectified"]["vertical"]


def test_depth_range_edge_cases():
    d = depth_range(500.0, 0.1, 0.0, (0.0, 50.0))
    assert d["z_max"] == math.inf and d["z_min"] == pytest.approx(1.0)
    with pytest.raises(CalibrationError, match="DMIN < DMAX"):
        depth_range(500.0, 0.1, 0.0, (50.0, 10.0))
