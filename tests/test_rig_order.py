"""Rigs in either order: a first camera on the right (or below) is matched mirrored, outputs stay in its frame.

Real data only: the bundled Teddy pair (Middlebury 2003 at quarter size, with ground truth for im0) fed
the other way round (im1 first, ``calibration.swapped()``), the same pair turned into a vertical rig,
and the OpenCV chessboard set calibrated with its sides swapped.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from calib.chessboard import calibrate_stereo_chessboard
from calib.io import load_calibration, save_calibration
from calib.model import StereoCalibration
from calib.rectification import undistort_points
from calib.summary import rig_summary
from cfpnet.data.disparity_io import read_pfm
from stereopipe.config import DepthConfig, DisparityConfig, PipelineConfig, RectifyConfig
from stereopipe.frame import StereoFrame
from stereopipe.images import read_image
from stereopipe.pipeline import Pipeline
from stereopipe.rectify.stage import Rectifier
from tests.conftest import EXAMPLE, data_path

MIRRORED = "matched mirrored"


def pipeline() -> Pipeline:
    """Rectify, SGM, depth (no cloud: faster, and the cloud is built from the same depth)."""
    return Pipeline.from_config(PipelineConfig((RectifyConfig(), DisparityConfig(method="sgm"), DepthConfig())))


def warp_to_second(disp: np.ndarray) -> np.ndarray:
    """Ground truth of the second camera from the first's: the pixel ``x`` with disparity ``d`` lands on
    ``x - d`` in the second image with the same disparity; where several land, the nearest wins."""
    h, w = disp.shape
    out = np.full_like(disp, np.nan)
    ys, xs = np.nonzero(np.isfinite(disp))
    d = disp[ys, xs]
    xt = np.round(xs - d).astype(int)
    ok = (xt >= 0) & (xt < w)
    order = np.argsort(d[ok])  # larger disparity (nearer) written last
    out[ys[ok][order], xt[ok][order]] = d[ok][order]
    return out


def bad_rate(disp: np.ndarray, conf: np.ndarray, gt: np.ndarray, threshold: float = 2.0) -> tuple[float, float]:
    """(fraction of measured pixels with ground truth off by more than ``threshold`` px, their coverage)."""
    m = np.isfinite(gt) & np.isfinite(disp) & (conf > 0)
    return float(np.mean(np.abs(disp[m] - gt[m]) > threshold)), float(m.mean())


@pytest.fixture(scope="module")
def teddy():
    calib = load_calibration(EXAMPLE / "calib.txt")
    im0, im1 = read_image(EXAMPLE / "im0.png"), read_image(EXAMPLE / "im1.png")
    gt0 = read_pfm(EXAMPLE / "disp0GT.pfm")
    p = pipeline()
    normal = p(StereoFrame(left=im0, right=im1, calibration=calib, name="normal"))
    swapped = p(StereoFrame(left=im1, right=im0, calibration=calib.swapped(), name="swapped"))
    return calib, gt0, normal, swapped


def test_swapped_calibration_is_the_same_rig_the_other_way_round() -> None:
    calib = load_calibration(EXAMPLE / "calib.txt")
    s = calib.swapped()
    assert s.T[0] == pytest.approx(calib.baseline) and s.is_rectified  # T_x > 0: first camera on the right
    assert np.allclose(s.swapped().T, calib.T) and np.allclose(s.swapped().K1, calib.K1)
    g, gs = Rectifier().geometry(calib), Rectifier().geometry(s)
    assert (g.mirrored, g.first_camera) == (False, "left")
    assert (gs.mirrored, gs.first_camera) == (True, "right")
    assert gs.baseline == pytest.approx(g.baseline) and gs.doffs == pytest.approx(g.doffs) == 52.0
    m = gs.as_matched()  # the mirrored images form a standard rig with the same depth formula
    assert not m.mirrored and m.doffs == pytest.approx(gs.doffs) and m.focal == gs.focal
    # Q for positive disparities: Z = f B / (d + doffs) > 0 at every disparity of the scene
    d = 30.0
    X = gs.Q_positive @ np.array([100.0, 50.0, d, 1.0])
    assert X[2] / X[3] == pytest.approx(gs.focal * gs.baseline / (d + gs.doffs))
    summary = rig_summary(s)["rectified"]
    assert summary["first_camera"] == "right" and summary["mirrored"] and summary["doffs_px"] == 52.0


def test_swapped_teddy_matches_the_ground_truth_of_its_first_camera(teddy) -> None:
    calib, gt0, normal, swapped = teddy
    gt1 = warp_to_second(gt0)  # im1's ground truth, in im1's pixels
    bad_n, cov_n = bad_rate(normal.disparity, normal.confidence, gt0)
    bad_s, cov_s = bad_rate(swapped.disparity, swapped.confidence, gt1)
    # measured: normal 6.6 % bad on 79 % of the pixels, swapped 4.0 % on 68 % (gt1 has holes)
    assert bad_n < 0.10 and bad_s < 0.10 and bad_s < bad_n + 0.02
    assert cov_s > 0.6
    assert swapped.info["disparity"]["mirrored"] and not normal.info["disparity"]["mirrored"]
    assert np.nanmin(swapped.disparity) >= 0  # positive disparities
    assert swapped.info["disparity"]["measured_fraction"] > 0.75  # before the fix: 25 % matched
    assert any(MIRRORED in w for w in swapped.warnings)
    assert not any(MIRRORED in w for w in normal.warnings)


def test_swapped_teddy_depth_and_points_are_in_the_first_camera_frame(teddy) -> None:
    calib, gt0, normal, swapped = teddy
    g = swapped.geometry
    gt1 = warp_to_second(gt0)
    z_gt = g.focal * g.baseline / (gt1 + g.doffs)
    m = np.isfinite(z_gt) & np.isfinite(swapped.depth) & (swapped.confidence > 0)
    rel = np.abs(swapped.depth[m] - z_gt[m]) / z_gt[m]
    assert np.median(rel) < 0.005 and np.mean(rel < 0.02) > 0.9  # measured: 0.22 %, 95.5 %
    assert np.nanmin(swapped.depth) > 0
    # the same 3-D point seen from im1 is the normal run's point moved by the baseline along x
    ys, xs = np.nonzero(np.isfinite(gt0) & np.isfinite(normal.points[..., 0]))
    d = gt0[ys, xs]
    x1 = np.round(xs - d).astype(int)
    ok = (x1 >= 0) & (np.abs(xs - d - x1) < 0.1)
    ys, xs, x1, d = ys[ok], xs[ok], x1[ok], d[ok]
    keep = gt1[ys, x1] == d  # visible in im1
    a, b = normal.points[ys[keep], xs[keep]], swapped.points[ys[keep], x1[keep]]
    both = np.isfinite(a).all(1) & np.isfinite(b).all(1)
    shift = np.median(b[both] - a[both], axis=0)
    assert shift == pytest.approx([-calib.baseline, 0.0, 0.0], abs=2e-3)


def vertical(calib: StereoCalibration) -> StereoCalibration:
    """The rig turned by 90 degrees (images transposed): the second camera below the first."""
    P = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, 1]])
    return StereoCalibration(K1=P @ calib.K1 @ P, D1=np.zeros(5), K2=P @ calib.K2 @ P, D2=np.zeros(5),
                             R=np.eye(3), T=P @ calib.T, image_size=calib.image_size[::-1], source="vertical")


@pytest.mark.parametrize("order", ["top", "bottom"])
def test_vertical_rig_in_either_order(order: str) -> None:
    """Teddy transposed is a real vertical rig; rectified depth must match the ground-truth depth mapped
    through the same rectification maps (R1 = I here, so depth along z is unchanged by rectifying)."""
    calib = load_calibration(EXAMPLE / "calib.txt")
    im0, im1 = read_image(EXAMPLE / "im0.png"), read_image(EXAMPLE / "im1.png")
    gt0 = read_pfm(EXAMPLE / "disp0GT.pfm")
    gt = gt0 if order == "top" else warp_to_second(gt0)
    z_gt = (calib.K1[0, 0] * calib.baseline / (gt + 52.0)).T  # doffs 52 px in either order
    first, second = (im0, im1) if order == "top" else (im1, im0)
    rig = vertical(calib) if order == "top" else vertical(calib.swapped())
    first, second = (np.ascontiguousarray(a.transpose(1, 0, 2)) for a in (first, second))
    frame = pipeline()(StereoFrame(left=first, right=second, calibration=rig, name=order))
    g = frame.geometry
    assert g.vertical and g.first_camera == order and g.mirrored == (order == "bottom")
    assert np.allclose(g.R1, np.eye(3))
    maps = np.asarray(Rectifier().maps(rig).maps[0])
    z_rect = cv2.remap(np.nan_to_num(z_gt, nan=0).astype(np.float32), maps[..., 0], maps[..., 1],
                       cv2.INTER_NEAREST)
    m = (z_rect > 0) & np.isfinite(frame.depth) & (frame.confidence > 0)
    rel = np.abs(frame.depth[m] - z_rect[m]) / z_rect[m]
    assert m.mean() > 0.5 and np.median(rel) < 0.01 and np.mean(rel < 0.02) > 0.85
    assert frame.info["disparity"]["measured_fraction"] > 0.6
    assert any(MIRRORED in w for w in frame.warnings) == (order == "bottom")


# ------------------------------------------------------------------------------------ chessboard

PATTERN = (9, 6)


@pytest.fixture(scope="module")
def chessboard():
    folder = data_path("calibration", "opencv_chessboard_9x6")
    left = sorted(folder.glob("left*.jpg"))
    right = [folder / p.name.replace("left", "right") for p in left]
    return left, right, calibrate_stereo_chessboard(right, left, pattern_size=PATTERN)  # swapped sides


def test_swapped_chessboard_calibration_says_the_first_camera_is_on_the_right(chessboard) -> None:
    left, right, res = chessboard
    c = res.calibration
    assert c.T[0] > 0 and res.rms_stereo < 1.0  # the right camera is the first one
    assert rig_summary(c)["rectified"]["first_camera"] == "right"
    normal = calibrate_stereo_chessboard(left, right, pattern_size=PATTERN).calibration
    assert np.allclose(c.T, normal.swapped().T, atol=0.05)  # squares; |T| = 3.34


def test_swapped_chessboard_corners_have_the_matched_disparity_and_depth(chessboard) -> None:
    """Every pair, right image first: the rectified corners give the true disparity x2 - x1 > 0; the
    pipeline's disparity and depth at the corners must agree."""
    left, right, res = chessboard
    c = res.calibration
    p = pipeline()
    errors, depth_rel = [], []
    for i, (lp, rp) in enumerate(zip(left, right, strict=True)):
        frame = p(StereoFrame(left=read_image(rp), right=read_image(lp), calibration=c, name=rp.stem))
        g = frame.geometry
        assert g.mirrored and not g.vertical
        x1 = undistort_points(res.corners_left[i], c.K1, c.D1, g.R1, g.P1)
        x2 = undistort_points(res.corners_right[i], c.K2, c.D2, g.R2, g.P2)
        d_true = x2[:, 0] - x1[:, 0]
        assert (d_true > 0).all()
        xi = np.round(x1).astype(int)
        d = frame.disparity[xi[:, 1], xi[:, 0]]
        z = frame.depth[xi[:, 1], xi[:, 0]]
        errors.append(np.abs(d - d_true))
        depth_rel.append(np.abs(z - g.focal * g.baseline / (d_true + g.doffs)) * (d_true + g.doffs)
                         / (g.focal * g.baseline))
    err, rel = np.concatenate(errors), np.concatenate(depth_rel)
    # measured over 13 x 54 corners: median 0.19 px, 85 % within 1 px (normal order: 0.20 px, 82 %)
    assert np.nanmedian(err) < 0.3 and np.nanmean(err < 1.0) > 0.75
    assert np.nanmedian(rel) < 0.005


# ------------------------------------------------------------------------------------ CLI


def test_cli_process_and_info_on_a_swapped_rig(tmp_path: Path, capsys) -> None:
    from tests.test_cli_process import run_main

    calib = load_calibration(EXAMPLE / "calib.txt")
    path = tmp_path / "swapped.yaml"
    save_calibration(calib.swapped(), path)
    res = run_main(capsys, "info", path)
    assert res.returncode == 0, res.stderr
    assert "camera 1 (LEFT images) on the right" in res.stdout and "mirrored" in res.stdout
    out = tmp_path / "out"
    res = run_main(capsys, "process", path, EXAMPLE / "im1.png", EXAMPLE / "im0.png", "-o", out,
                   "--method", "sgm")
    assert res.returncode == 0, res.stderr
    assert MIRRORED in res.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["calibration"]["rectified"]["first_camera"] == "right"
    assert report["calibration"]["rectified"]["mirrored"] is True
    assert any(MIRRORED in w for w in report["warnings"])
    assert report["measured_fraction"] > 0.75 and report["valid_fraction"] == report["measured_fraction"]
    assert report["depth_stats_m"]["median"] == pytest.approx(1.46, abs=0.02)  # the normal run's median


def test_cli_calibrate_says_which_camera_is_on_which_side(tmp_path: Path, capsys) -> None:
    from tests.test_cli_process import run_main

    folder = data_path("calibration", "opencv_chessboard_9x6")
    res = run_main(capsys, "calibrate", str(folder / "right*.jpg"), str(folder / "left*.jpg"),
                   "-o", tmp_path / "c.yaml")
    assert res.returncode == 0, res.stderr
    assert "camera 1 (LEFT images) on the right, camera 2 (RIGHT images) on the left" in res.stdout
    res = run_main(capsys, "calibrate", str(folder / "left*.jpg"), str(folder / "right*.jpg"),
                   "-o", tmp_path / "d.yaml")
    assert "camera 1 (LEFT images) on the left" in res.stdout and "mirrored" not in res.stdout
