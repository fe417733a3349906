"""Disparity to depth and points: Middlebury ground truth against calib.txt by hand, cv2 and Q."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from conftest import data_path

from calib.formats.middlebury import parse_values
from calib.io import load_calibration
from calib.model import StereoCalibration
from cfpnet.data.disparity_io import read_pfm
from stereopipe.depth import (
    DepthStage,
    depth_from_disparity,
    disparity_to_depth,
    disparity_to_points,
    points_from_disparity,
)
from stereopipe.errors import ConfigError, EmptyResultError
from stereopipe.frame import StereoFrame
from stereopipe.geometry import RectifiedGeometry


def parse_calib_txt(path) -> dict[str, np.ndarray | float]:
    """The raw numbers of a calib.txt (matrices, baseline in mm, doffs), not the calibration built from them."""
    return parse_values(path.read_text(), str(path))


@pytest.fixture(scope="module")
def motorcycle():
    p = data_path("middlebury2014_q", "Motorcycle")
    c = parse_calib_txt(p / "calib.txt")
    gt = read_pfm(p / "disp0GT.pfm")
    calib = StereoCalibration(
        K1=c["cam0"],
        D1=np.zeros(5),
        K2=c["cam1"],
        D2=np.zeros(5),
        R=np.eye(3),
        T=[-c["baseline"] / 1000.0, 0.0, 0.0],
        image_size=(int(c["width"]), int(c["height"])),
        source_units="mm",
        source=str(p / "calib.txt"),
    )
    return p, c, gt, RectifiedGeometry.from_rectified_calibration(calib)


def test_ground_truth_depth_through_the_stage_matches_calib_txt(motorcycle) -> None:
    _, c, gt, geometry = motorcycle
    assert gt.shape == (int(c["height"]), int(c["width"]))
    frame = StereoFrame(left=np.zeros((*gt.shape, 3), np.uint8), right=np.zeros((*gt.shape, 3), np.uint8))
    frame.geometry, frame.disparity = geometry, gt
    frame = DepthStage()(frame)
    f = c["cam0"][0, 0]
    z_mm = c["baseline"] * f / (gt.astype(np.float64) + c["doffs"])  # calib.txt's own formula
    valid = np.isfinite(gt)
    assert np.array_equal(np.isfinite(frame.depth), valid)
    rel = np.abs(frame.depth[valid] * 1000.0 - z_mm[valid]) / z_mm[valid]
    assert rel.max() < 1e-3
    assert np.all(np.abs(frame.points[..., 2][valid] - frame.depth[valid]) <= 1e-5 * frame.depth[valid])
    assert frame.info["depth"]["valid_fraction"] == pytest.approx(valid.mean())
    assert 1.0 < frame.info["depth"]["median"] < 10.0  # metres: a motorcycle a few metres away
    assert "depth" in frame.timings


def test_with_the_project_calibration_reader(motorcycle) -> None:
    p, c, gt, by_hand = motorcycle
    g = RectifiedGeometry.from_rectified_calibration(load_calibration(p / "calib.txt"))
    assert g.focal == pytest.approx(by_hand.focal) and g.doffs == pytest.approx(c["doffs"])
    assert g.baseline == pytest.approx(c["baseline"] / 1000.0)
    z = disparity_to_depth(gt, g)
    z_mm = c["baseline"] * c["cam0"][0, 0] / (gt + c["doffs"])
    v = np.isfinite(gt)
    assert np.max(np.abs(z[v] * 1000 - z_mm[v]) / z_mm[v]) < 1e-3


def test_points_agree_with_cv2_reproject_and_own_q(motorcycle) -> None:
    _, _, gt, g = motorcycle
    pts = disparity_to_points(gt, g.Q)
    ref = cv2.reprojectImageTo3D(np.nan_to_num(gt, nan=0.0).astype(np.float32), g.Q.astype(np.float64))
    v = np.isfinite(gt)
    np.testing.assert_allclose(pts[v], ref[v], rtol=1e-4, atol=1e-5)
    assert np.isnan(pts[~v]).all()
    # the stage's own Q: Q [x y d 1] by hand for a few pixels
    ys, xs = np.nonzero(v)
    for y, x in list(zip(ys, xs, strict=True))[:: len(ys) // 7]:
        X = g.Q @ np.array([x, y, gt[y, x], 1.0])
        np.testing.assert_allclose(pts[y, x], X[:3] / X[3], rtol=1e-5)
    np.testing.assert_allclose(pts[..., 2][v], disparity_to_depth(gt, g)[v], rtol=1e-5)


def test_tensor_functions_are_batched_and_reject_bad_shapes() -> None:
    d = torch.tensor([[[[10.0, 20.0], [float("nan"), -5.0]]], [[[40.0, 1.0], [2.0, 3.0]]]])  # 2x1x2x2
    z = depth_from_disparity(d, focal=torch.tensor([100.0, 200.0]), baseline=0.5, doffs=0.0)
    assert z.shape == d.shape
    assert z[0, 0, 0, 0] == pytest.approx(5.0) and z[1, 0, 0, 0] == pytest.approx(2.5)
    assert torch.isnan(z[0, 0, 1]).all()  # NaN and negative disparity: invalid
    Q = torch.tensor([[1, 0, 0, -1.0], [0, 1, 0, -1.0], [0, 0, 0, 100.0], [0, 0, 2.0, 0]])
    p = points_from_disparity(d, Q)
    assert p.shape == (2, 3, 2, 2)
    assert p[0, 2, 0, 0] == pytest.approx(5.0) and p[0, 0, 0, 0] == pytest.approx(-1 / 20)
    with pytest.raises(ValueError):
        depth_from_disparity(d[:, 0], 1.0, 1.0)


def test_stage_depth_range_and_errors(motorcycle) -> None:
    _, _, gt, g = motorcycle
    frame = StereoFrame(left=np.zeros((*gt.shape, 3), np.uint8), right=np.zeros((*gt.shape, 3), np.uint8))
    frame.geometry, frame.disparity = g, gt
    out = DepthStage(z_range=(2.0, 3.0))(frame)
    z = out.depth[np.isfinite(out.depth)]
    assert z.size > 0 and z.min() >= 2.0 and z.max() <= 3.0
    assert np.array_equal(np.isfinite(out.depth), np.isfinite(out.points).all(axis=-1))
    with pytest.raises(EmptyResultError):
        DepthStage(z_range=(100.0, 200.0))(frame)
    with pytest.raises(ConfigError):
        DepthStage(z_range=(3.0, 2.0))
    frame.geometry = None
    with pytest.raises(ConfigError, match="geometry"):
        DepthStage()(frame)


def test_calib_txt_fields_of_a_respaced_copy() -> None:
    # MotorcycleE's calib.txt is re-spaced (blanks around '=', brackets and ';'): the same numbers.
    a = parse_calib_txt(data_path("middlebury2014_q", "Motorcycle", "calib.txt"))
    b = parse_calib_txt(data_path("middlebury2014_q", "MotorcycleE", "calib.txt"))
    np.testing.assert_array_equal(a["cam0"], b["cam0"])
    assert a["doffs"] == b["doffs"] and a["baseline"] == b["baseline"] and a["ndisp"] == b["ndisp"]
