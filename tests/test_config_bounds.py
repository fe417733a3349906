"""Bounds found by fuzzing: values that crashed Open3D or OpenCV, overflowed a C int or asked for
unbounded memory are ConfigErrors naming the field, and the CLI exits with one line."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from stereopipe.config import (
    INT_MAX,
    MAX_CONFIDENCE_RADIUS,
    MAX_NEIGHBORS,
    MAX_NORMAL_WINDOW,
    MAX_POISSON_DEPTH,
    MAX_PRE_FILTER_CAP,
    MAX_SGM_BLOCK,
    MAX_SGM_P2,
    MAX_SPECKLE_RANGE,
    CFPNetParams,
    DepthConfig,
    DisparityConfig,
    MeshConfig,
    PipelineConfig,
    PointCloudConfig,
    SGMParams,
    load_config,
)
from stereopipe.errors import ConfigError
from tests.conftest import EXAMPLE, run_main


def _yaml(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "pipe.yaml"
    path.write_text(text)
    return path


# ------------------------------------------------------------------------ neighbours, depths, windows


@pytest.mark.parametrize("k", [0, 1, 2])
def test_knn_normals_need_three_neighbours(k: int) -> None:
    with pytest.raises(ConfigError) as err:
        PointCloudConfig.from_dict({"normals": "knn", "normal_neighbors": k})
    assert str(err.value) == f"pointcloud.normal_neighbors: expected an integer >= 3 (a plane needs 3 points), got {k}"
    assert PointCloudConfig(normals="knn", normal_neighbors=3).normal_neighbors == 3


@pytest.mark.parametrize(("cls", "options", "field", "bound"), [
    (PointCloudConfig, {"normals": "knn"}, "normal_neighbors", MAX_NEIGHBORS),
    (PointCloudConfig, {"outliers": "statistical"}, "outlier_neighbors", MAX_NEIGHBORS),
    (MeshConfig, {"method": "poisson"}, "poisson_depth", MAX_POISSON_DEPTH),
    (CFPNetParams, {}, "confidence_radius", MAX_CONFIDENCE_RADIUS),
])
def test_sizes_that_allocate_with_the_value_are_bounded(cls: type, options: dict, field: str, bound: int) -> None:
    assert getattr(cls.from_dict({**options, field: bound}), field) == bound
    for huge in (bound + 1, 10**9, 10**20):
        with pytest.raises(ConfigError, match=rf"\.{field}: expected an integer <= {bound} \(.+\), got {huge}$"):
            cls.from_dict({**options, field: huge})


def test_poisson_depth_30_and_huge_normal_window_are_refused_from_yaml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"pipe.yaml: mesh.poisson_depth: expected an integer <= 16 .*got 30$"):
        load_config(_yaml(tmp_path, "stages: [rectify, depth, pointcloud, {mesh: {method: poisson, "
                                    "poisson_depth: 30}}]\n"))
    assert PointCloudConfig(normal_window=MAX_NORMAL_WINDOW).normal_window == MAX_NORMAL_WINDOW
    with pytest.raises(ConfigError, match=r"pointcloud.normal_window: expected an odd number of pixels in 1\.\.255"):
        PointCloudConfig.from_dict({"normal_window": 10**6 + 1})


def test_confidence_radius_bound_covers_the_widest_network() -> None:
    from cfpnet.config import LIMITS

    assert MAX_CONFIDENCE_RADIUS == LIMITS["max_disparity"][1]


# ------------------------------------------------------------------------------------ SGM C ints


@pytest.mark.parametrize(("field", "value", "expected"), [
    ("uniqueness_ratio", 10**20, "an integer <= 99 (a percentage; 100 crashes OpenCV's sgbm_3way mode)"),
    ("uniqueness_ratio", 100, "an integer <= 99 (a percentage; 100 crashes OpenCV's sgbm_3way mode)"),
    ("speckle_window_size", 99999999999, "an integer <= 2147483647 (a C int)"),
    ("speckle_range", 2**31, "an integer <= 4096 (pixels; OpenCV's disparities span at most 4096 px)"),
    ("pre_filter_cap", 128, "an integer <= 127 (OpenCV keeps twice the cap in 8 bits)"),
    ("disp12_max_diff", 2**31, "a C int (negative: off)"),
    ("disp12_max_diff", -(2**31) - 1, "a C int (negative: off)"),
    ("p2", 1e12, f"p2 · 3 · block_size² <= {MAX_SGM_P2}, i.e. p2 <= 436.9 for block_size 5 (OpenCV's SGBM "
                 "keeps path costs in 16 bits and matches nothing beyond)"),
    ("p2", 437, f"p2 · 3 · block_size² <= {MAX_SGM_P2}, i.e. p2 <= 436.9 for block_size 5 (OpenCV's SGBM "
                "keeps path costs in 16 bits and matches nothing beyond)"),
])
def test_sgm_integers_fit_opencv(field: str, value: Any, expected: str) -> None:
    for options in ({"method": "sgm", field: value}, {"method": "auto", "sgm": {field: value}}):
        with pytest.raises(ConfigError) as err:
            DisparityConfig.from_dict(options)
        assert str(err.value) == f"sgm.{field}: expected {expected}, got {value!r}"


def test_the_largest_sgm_settings_reach_opencv() -> None:
    """The bounds are enough: the extreme accepted values build a StereoSGBM and match (no overflow, no
    SIGFPE of the 3-way mode)."""
    from stereopipe.matchers.range import DisparityRange
    from stereopipe.matchers.sgm import SGMMatcher

    rng = DisparityRange(min_disparity=0, num_disparities=16, source="max_disparity", warnings=[])
    top = SGMParams(block_size=MAX_SGM_BLOCK, p1=0.1, p2=MAX_SGM_P2 / (3 * MAX_SGM_BLOCK**2), uniqueness_ratio=99,
                    speckle_window_size=INT_MAX, speckle_range=MAX_SPECKLE_RANGE, disp12_max_diff=-INT_MAX - 1,
                    pre_filter_cap=MAX_PRE_FILTER_CAP)
    SGMMatcher(top).create(rng, channels=3)
    img = np.random.default_rng(0).integers(0, 255, (48, 64, 3)).astype(np.uint8)
    res = SGMMatcher(SGMParams(uniqueness_ratio=99, speckle_range=MAX_SPECKLE_RANGE)).match(img, img, max_disparity=16)
    assert res.disparity.shape == (48, 64)
    # the largest accepted P2 still matches (one more and OpenCV's int16 path costs match nothing)
    top_p2 = SGMMatcher(p2=MAX_SGM_P2 // 75, fill_holes=False).match(img, img, max_disparity=16)
    assert top_p2.info["density_raw"] > 0.5


# ------------------------------------------------------------------------------------ nested options


@pytest.mark.parametrize(("options", "message"), [
    ({"method": "sgm", "sgm": 5}, "option 'sgm' must be a mapping of SGM options, got 5"),
    ({"method": "sgm", "mode": "hh", "sgm": 5}, "option 'sgm' must be a mapping of SGM options, got 5"),
    ({"sgm": [1, 2]}, "option 'sgm' must be a mapping of SGM options, got [1, 2]"),
    ({"method": "sgm", "cfpnet": 5}, "option 'cfpnet' must be a mapping of CFP-Net options, got 5"),
    ({"method": "cfpnet", "cfpnet": "fast"}, "option 'cfpnet' must be a mapping of CFP-Net options, got 'fast'"),
    ({"cfpnet": 0}, "option 'cfpnet' must be a mapping of CFP-Net options, got 0"),
])
def test_nested_options_that_are_not_a_mapping(options: dict, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        DisparityConfig.from_dict(options)
    assert str(err.value) == f"stage 'disparity': {message}"


def test_options_that_are_not_a_mapping_elsewhere(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"pipe.yaml: stage 'disparity': option 'sgm' must be a mapping of SGM"):
        load_config(_yaml(tmp_path, "stages: [rectify, {disparity: {method: sgm, sgm: 5}}, depth]\n"))
    with pytest.raises(ConfigError, match=r"^stage 'disparity', sgm: options must be a mapping, got 5$"):
        SGMParams.from_dict(5)
    with pytest.raises(ConfigError, match=r"^stage 'depth': options must be a mapping, got 'x'$"):
        DepthConfig.from_dict("x")
    with pytest.raises(ConfigError, match=r"^stages\[1\] \(depth\): options must be a mapping, got 0$"):
        PipelineConfig.from_list(["rectify", {"depth": 0}])
    # null is no options
    assert DisparityConfig.from_dict({"method": "sgm", "sgm": None, "cfpnet": None}) == DisparityConfig(method="sgm")
    assert PipelineConfig.from_list([{"depth": None}]).stages == (DepthConfig(),)


def test_yaml_number_too_long_to_read(tmp_path: Path) -> None:
    path = _yaml(tmp_path, f"stages: [{{disparity: {{method: sgm, uniqueness_ratio: {'9' * 5000}}}}}]\n")
    with pytest.raises(ConfigError, match=r"pipe.yaml: not valid YAML \(.*4300 digits"):
        load_config(path)
    with pytest.raises(ConfigError) as err:  # a 4000-digit value is shown by its start
        SGMParams(uniqueness_ratio=int("9" * 4000))
    assert str(err.value).endswith(f"got {'9' * 77}...")


# ------------------------------------------------------------------------------------ depth device


@pytest.mark.parametrize(("device", "reason"), [
    ("tpu", "is not usable here (Expected one of cpu, cuda"),
    ("CPU", "is not usable here (Expected one of cpu, cuda"),
    ("cuda:7", "is not usable here"),
    ("meta", "holds no data (use cpu or cuda)"),
])
def test_depth_device_is_checked_like_the_rectify_device(device: str, reason: str) -> None:
    import torch

    if device == "cuda:7" and torch.cuda.device_count() > 7:
        pytest.skip("this machine has a cuda:7")
    from stereopipe.depth import DepthStage
    from stereopipe.pipeline import Pipeline

    with pytest.raises(ConfigError) as err:
        DepthStage(device=device)
    assert str(err.value).startswith(f"depth.device: '{device}' {reason}")
    with pytest.raises(ConfigError, match="^depth.device: "):
        Pipeline.from_config(PipelineConfig((DepthConfig(device=device),)))
    assert DepthStage(device="cpu").device == "cpu"


# ------------------------------------------------------------------------------------ the CLI


@pytest.mark.parametrize(("stages", "needle"), [
    pytest.param("[rectify, {disparity: {method: sgm}}, depth, {pointcloud: {normals: knn, normal_neighbors: 0}}]",
                 "pointcloud.normal_neighbors: expected an integer >= 3", id="normal_neighbors-0"),  # was SIGSEGV
    pytest.param("[rectify, {disparity: {method: sgm}}, depth, {pointcloud: {normals: knn, "
                 "normal_neighbors: 1000000000}}]",
                 "pointcloud.normal_neighbors: expected an integer <= 1000", id="normal_neighbors-1e9"),
    pytest.param("[rectify, {disparity: {method: sgm}}, depth, pointcloud, {mesh: {method: poisson, "
                 "poisson_depth: 30}}]", "mesh.poisson_depth: expected an integer <= 16", id="poisson_depth-30"),
    pytest.param("[rectify, {disparity: {method: sgm, uniqueness_ratio: 100000000000000000000}}, depth]",
                 "sgm.uniqueness_ratio: expected an integer <= 99", id="uniqueness_ratio-1e20"),
    pytest.param("[rectify, {disparity: {method: sgm, uniqueness_ratio: 100}}, depth]",
                 "sgm.uniqueness_ratio: expected an integer <= 99", id="uniqueness_ratio-100"),  # was SIGFPE
    pytest.param("[rectify, {disparity: {method: sgm, sgm: {speckle_range: 2147483648}}}, depth]",
                 "sgm.speckle_range: expected an integer <= 4096", id="speckle_range-2**31"),
    pytest.param("[rectify, {disparity: {method: sgm, sgm: 5}}, depth]",
                 "stage 'disparity': option 'sgm' must be a mapping of SGM options, got 5", id="sgm-5"),
    pytest.param("[rectify, {disparity: {method: sgm}}, {depth: {device: tpu}}]",
                 "depth.device: 'tpu' is not usable here", id="depth-device-tpu"),
])
def test_cli_refuses_in_one_line(tmp_path: Path, capsys, stages: str, needle: str) -> None:
    cfg = _yaml(tmp_path, f"stages: {stages}\n")
    out = tmp_path / "out"
    res = run_main(capsys, "process", EXAMPLE / "calib.txt", EXAMPLE / "im0.png", EXAMPLE / "im1.png",
                   "--method", "sgm", "--config", cfg, "-o", out)
    assert res.returncode == 1, res.stderr
    assert "Traceback" not in res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("stereopipe: error: ") and needle in lines[0], res.stderr
    assert not out.exists()


@pytest.mark.parametrize("kwargs", [{"normal_neighbors": 0}, {"normal_neighbors": 10**9}, {"outlier_neighbors": -1},
                                    {"normal_window": 100001}, {"normals": "magic"}, {"max_depth_jump": 0}])
def test_a_point_cloud_stage_built_in_python_has_the_same_bounds(kwargs):
    """``PointCloudStage(normal_neighbors=0)`` used to reach Open3D (a segfault) when built directly."""
    from stereopipe.pointcloud import PointCloudStage

    with pytest.raises(ConfigError, match=f"pointcloud.{next(iter(kwargs))}"):
        PointCloudStage(**kwargs)


@pytest.mark.parametrize("kwargs", [{"poisson_depth": 30}, {"method": "magic"}, {"radii": [-1.0]},
                                    {"density_quantile": 1.0}, {"max_edge": 0}])
def test_a_mesh_stage_built_in_python_has_the_same_bounds(kwargs):
    from stereopipe.mesh import MeshStage

    with pytest.raises(ConfigError, match=f"mesh.{next(iter(kwargs))}"):
        MeshStage(**kwargs)
