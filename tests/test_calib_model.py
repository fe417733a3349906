"""StereoCalibration validation and scaled() on a real Middlebury calibration."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import data_path

from calib.errors import CalibrationError
from calib.io import load_calibration
from calib.model import StereoCalibration

K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])


def _rig(**kw) -> StereoCalibration:
    fields = dict(
        K1=K,
        D1=np.zeros(5),
        K2=K,
        D2=np.zeros(5),
        R=np.eye(3),
        T=np.array([-0.1, 0, 0]),
        image_size=(640, 480),
    )
    fields.update(kw)
    return StereoCalibration(**fields)


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"T": np.zeros(3)}, "T"),
        ({"K1": np.full((3, 3), np.nan)}, "K1"),
        ({"R": np.diag([1.0, 1.0, -1.0])}, "R"),
        ({"R": np.eye(3) * 1.01}, "R"),
        ({"D2": np.zeros(3)}, "D2"),
        ({"image_size": (0, 480)}, "image_size"),
        ({"K2": np.array([[-500.0, 0, 320], [0, 500, 240], [0, 0, 1]])}, "K2"),
    ],
)
def test_validation(kw: dict, field: str):
    with pytest.raises(CalibrationError, match=f"field '{field}'"):
        _rig(**kw)


def test_scaled_keeps_metric_depth():
    calib = load_calibration(data_path("middlebury2014_q", "Adirondack", "calib.txt"))
    half = calib.scaled((calib.image_size[0] // 2, calib.image_size[1] // 2))
    sx = half.image_size[0] / calib.image_size[0]
    assert half.baseline == calib.baseline and half.is_rectified
    # the same scene point: disparity and pixel coordinates scale, depth does not
    x, y, d = 300.0, 200.0, 40.0
    X = calib.Q @ [x, y, d, 1.0]
    Xh = half.Q @ [(x + 0.5) * sx - 0.5, (y + 0.5) * sx - 0.5, d * sx, 1.0]
    np.testing.assert_allclose(Xh[:3] / Xh[3], X[:3] / X[3], rtol=1e-9)
    assert half.ndisp == int(np.ceil(calib.ndisp * sx))
