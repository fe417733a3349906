"""No silent garbage: warnings for untrustworthy results, measured vs filled pixels, impossible settings.

Real data: the bundled Teddy pair, fed correctly, swapped without saying so, and as one image twice.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from calib.errors import CalibrationError
from calib.io import load_calibration
from stereopipe import sanity
from stereopipe.config import DepthConfig, DisparityConfig, PipelineConfig, PointCloudConfig, RectifyConfig, SGMParams
from stereopipe.depth import DepthStage
from stereopipe.errors import ConfigError, EmptyResultError, InputError
from stereopipe.frame import StereoFrame
from stereopipe.images import read_image
from stereopipe.matchers.sgm import SGMMatcher
from stereopipe.pipeline import Pipeline
from stereopipe.report import frame_report
from tests.conftest import EXAMPLE, data_path


def pipeline(z_range=None) -> Pipeline:
    return Pipeline.from_config(PipelineConfig((RectifyConfig(), DisparityConfig(method="sgm"),
                                                DepthConfig(z_range=z_range))))


@pytest.fixture(scope="module")
def teddy():
    return (load_calibration(EXAMPLE / "calib.txt"), read_image(EXAMPLE / "im0.png"),
            read_image(EXAMPLE / "im1.png"))


def has(frame_or_report, text: str) -> bool:
    warnings = frame_or_report.warnings if isinstance(frame_or_report, StereoFrame) else frame_or_report["warnings"]
    return any(text in w for w in warnings)


def test_a_correct_pair_gives_no_warning_and_separates_measured_from_filled(teddy) -> None:
    calib, im0, im1 = teddy
    frame = pipeline()(StereoFrame(left=im0, right=im1, calibration=calib, name="teddy"))
    assert frame.warnings == []
    report = frame_report(frame)
    assert np.isfinite(frame.disparity).mean() == 1.0  # SGM filled every hole...
    assert report["measured_fraction"] == pytest.approx(0.87, abs=0.02)  # ...but measured 87 %
    assert report["valid_fraction"] == report["measured_fraction"]
    assert report["filled_fraction"] == pytest.approx(1 - report["measured_fraction"], abs=1e-9)
    assert report["disparity"]["measured_fraction"] == report["measured_fraction"]


def test_swapped_images_are_flagged(teddy) -> None:
    """The issue's case: images swapped but calibration not: 25 % matched, 75 % filled, exit 0 before."""
    calib, im0, im1 = teddy
    frame = pipeline()(StereoFrame(left=im1, right=im0, calibration=calib, name="swapped"))
    report = frame_report(frame)
    assert report["measured_fraction"] < 0.3 and report["filled_fraction"] > 0.6
    assert has(report, "% of the pixels were matched") and has(report, "sit at the search limits")


def test_identical_and_blank_images_are_flagged(teddy) -> None:
    calib, im0, _ = teddy
    frame = pipeline()(StereoFrame(left=im0, right=im0.copy(), calibration=calib, name="same"))
    assert has(frame, "images are identical") and has(frame, "sit at the search limits")
    blank = np.full_like(im0, 128)
    assert any("right image is blank" in w for w in sanity.pair_warnings(im0, blank))
    assert sanity.pair_warnings(im0, read_image(EXAMPLE / "im1.png")) == []


def test_depth_range_that_misses_the_scene(teddy) -> None:
    calib, im0, im1 = teddy
    with pytest.raises(EmptyResultError, match="misses the scene"):  # Teddy lies at 1.3 .. 1.8 m
        pipeline(z_range=(5.0, 10.0))(StereoFrame(left=im0, right=im1, calibration=calib))
    frame = pipeline(z_range=(0.5, 1.3))(StereoFrame(left=im0, right=im1, calibration=calib))  # 5 % inside
    assert has(frame, "misses the scene")
    frame = pipeline(z_range=(1.0, 3.0))(StereoFrame(left=im0, right=im1, calibration=calib))
    assert not has(frame, "misses the scene")


def test_depth_stage_warns_without_raising_when_some_depth_is_left() -> None:
    depth = np.full((10, 10), 2.0, np.float32)
    depth[0, 0] = 0.5
    assert sanity.depth_range_warnings(depth, (0.1, 1.0))
    assert sanity.depth_range_warnings(depth, (None, 3.0)) == []
    assert sanity.depth_range_warnings(depth, None) == []
    assert DepthStage(z_range=(0.1, 1.0)).z_range == (0.1, 1.0)


def test_unknown_units_are_flagged_once() -> None:
    folder = data_path("calibration", "opencv_chessboard_9x6")
    calib = load_calibration(folder / "extrinsics.yml", (640, 480))
    assert calib.source_units == "squares"
    left, right = read_image(folder / "left01.jpg"), read_image(folder / "right01.jpg")
    frame = StereoFrame(left=left, right=right, calibration=calib)
    frame.warn(sanity.units_warnings("squares")[0])  # as stereopipe.run.load_frame does
    frame = pipeline()(frame)
    assert sum("no metric scale" in w for w in frame.warnings) == 1
    assert sanity.units_warnings("m") == [] and sanity.units_warnings("")


def test_impossible_settings_are_refused(teddy) -> None:
    calib, im0, _ = teddy
    for bad in (math.nan, math.inf, -1.0):
        with pytest.raises(ConfigError, match="voxel_size"):
            PointCloudConfig(voxel_size=bad)
    with pytest.raises(ConfigError, match="block_size"):
        SGMParams(block_size=10**9 + 1)
    with pytest.raises(ConfigError, match="p2"):
        SGMParams(p2=math.inf)
    with pytest.raises(ConfigError, match="lr_tolerance"):
        SGMParams(lr_tolerance=math.nan)
    assert DisparityConfig(depth_range=(1.0, math.inf)).depth_range == (1.0, math.inf)  # open far end
    with pytest.raises(ConfigError, match="depth_range"):
        DisparityConfig(depth_range=(math.nan, 2.0))
    for size in ((1e30, 375), (math.nan, 375), (450.5, 375), (0, 375)):
        with pytest.raises(CalibrationError, match="image size"):
            calib.scaled(size)
    for shape in ((4, 4, 3), (40, 20, 3)):  # smaller than the 5 px block / the block + 16 disparities
        tiny = np.zeros(shape, np.uint8)
        with pytest.raises(InputError, match="too small for SGM"):
            SGMMatcher().match(tiny, tiny)
    # --method cfpnet fuses with SGM by default: its message says why SGM's size limit applies
    from stereopipe.matchers.select import select_matcher

    cfpnet_matcher, _ = select_matcher(DisparityConfig(method="cfpnet", fusion=True))
    tiny = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(InputError, match=r"too small for SGM.*--method cfpnet runs SGM beside the network"):
        cfpnet_matcher.match(tiny, tiny)


def test_cli_refuses_a_nan_voxel_size_and_a_huge_image_size(tmp_path: Path, capsys) -> None:
    from tests.test_cli_process import run_main

    config = tmp_path / "c.yaml"
    config.write_text("stages:\n  - rectify\n  - disparity: {method: sgm}\n  - depth\n"
                      "  - pointcloud: {voxel_size: .nan}\n")
    res = run_main(capsys, "process", EXAMPLE / "calib.txt", EXAMPLE / "im0.png", EXAMPLE / "im1.png",
                   "--config", config, "-o", tmp_path / "out")
    assert res.returncode == 1 and "voxel_size" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()
    calib = tmp_path / "calib.txt"
    calib.write_text((EXAMPLE / "calib.txt").read_text().replace("width= 450", "width= 1e30"))
    res = run_main(capsys, "info", calib)
    assert res.returncode == 1 and "image size" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_cli_prints_the_warnings_and_the_report_has_them(tmp_path: Path, capsys) -> None:
    from tests.test_cli_process import run_main

    out = tmp_path / "out"
    res = run_main(capsys, "process", EXAMPLE / "calib.txt", EXAMPLE / "im1.png", EXAMPLE / "im0.png",
                   "-o", out, "--method", "sgm")
    assert res.returncode == 0, res.stderr
    assert "% of the pixels were matched" in res.stderr and "search limits" in res.stderr
    report = json.loads((out / "report.json").read_text())
    assert has(report, "% of the pixels were matched") and report["measured_fraction"] < 0.3
