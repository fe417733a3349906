"""The typed stage configuration: validation once, YAML loading with unknown keys named, CLI flags
overriding the loaded configuration, and the stages built from it."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest

from stereopipe.cli.process import FLAG_FIELDS, apply_flags
from stereopipe.config import (
    CFPNET_DTYPES,
    MESH_METHODS,
    RECTIFY_BACKENDS,
    RECTIFY_INTERPOLATIONS,
    SGM_MODES,
    CFPNetParams,
    DepthConfig,
    DisparityConfig,
    MeshConfig,
    PipelineConfig,
    PointCloudConfig,
    ProcessConfig,
    RectifyConfig,
    SGMParams,
    load_config,
)
from stereopipe.errors import ConfigError
from stereopipe.pipeline import Pipeline

DISPARITY_FIELDS = (
    "method, max_disparity, depth_range, weights, device, dtype, fusion, fusion_weights, fusion_refine, fallback, sgm, "
    "cfpnet")


def _yaml(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "pipe.yaml"
    path.write_text(text)
    return path


def test_unknown_yaml_key_is_named_with_the_known_ones(tmp_path: Path) -> None:
    path = _yaml(tmp_path, "stages: [rectify, {disparity: {method: cfpnet, fuson: true}}, depth]\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    text = str(err.value)
    assert text.startswith(f"{path}: stage 'disparity': unknown option 'fuson' (known: {DISPARITY_FIELDS})")
    assert "or an option of cfpnet: memory_limit_bytes" in text
    with pytest.raises(ConfigError, match=r"stage 'pointcloud': unknown options 'voxel', 'std' \(known: z_range, "
                                          r"min_confidence, voxel_size,"):
        load_config(_yaml(tmp_path, "stages: [{pointcloud: {voxel: 0.1, std: 2}}]\n"))
    with pytest.raises(ConfigError, match=r"stage 'disparity', sgm: unknown option 'blocksize' \(known: mode, "
                                          r"block_size,"):
        load_config(_yaml(tmp_path, "stages: [{disparity: {sgm: {blocksize: 5}}}]\n"))
    with pytest.raises(ConfigError, match="unknown option 'mode'.*matcher options go under 'sgm:' or 'cfpnet:'"):
        load_config(_yaml(tmp_path, "stages: [{disparity: {method: auto, mode: hh}}]\n"))
    with pytest.raises(ConfigError, match=r"config: unknown key 'stage' \(known: stages, rescale_calibration,"):
        load_config(_yaml(tmp_path, "stage: [rectify]\n"))
    with pytest.raises(ConfigError, match=r"unknown stage type 'warp' \(known: depth, disparity, mesh, "):
        load_config(_yaml(tmp_path, "stages: [warp]\n"))


def test_documented_yaml_shape_loads_into_the_stage_configs(tmp_path: Path) -> None:
    path = _yaml(tmp_path, "stages:\n  - rectify: {alpha: 0}\n  - disparity: {method: sgm, mode: sgbm_3way}\n"
                           "  - depth: {}\n  - pointcloud: {voxel_size: 0.005}\n  - mesh: {method: poisson}\n"
                           "ascii_ply: true\n")
    config = load_config(path)
    assert config.ascii_ply is True
    stages = config.pipeline.stages
    assert [type(s) for s in stages] == [RectifyConfig, DisparityConfig, DepthConfig, PointCloudConfig, MeshConfig]
    disparity = config.pipeline.get("disparity")
    assert disparity.method == "sgm" and disparity.sgm == SGMParams(mode="sgbm_3way")  # flat key -> sgm
    assert config.pipeline.get("pointcloud").voxel_size == 0.005
    one_line = PipelineConfig.from_list(
        ["rectify", {"disparity": {"method": "sgm"}}, "depth", {"pointcloud": {"voxel_size": 0.005}}])
    assert one_line.stages == stages[:4]
    pipe = Pipeline.from_config(path)
    assert [s.name for s in pipe] == ["rectify", "disparity", "depth", "pointcloud", "mesh"]
    assert pipe["disparity"].matcher.params.mode == "sgbm_3way"
    assert pipe["pointcloud"].voxel_size == 0.005


def test_stage_configs_validate_once_naming_field_and_expectation() -> None:
    cases = [
        (lambda: RectifyConfig(alpha=2), "rectify.alpha: expected -1 or a value in [0, 1], got 2"),
        (lambda: RectifyConfig(backend="gl"), "rectify.backend: expected one of auto, cv2, kornia, got 'gl'"),
        (lambda: DisparityConfig(method="best"), "disparity.method: expected one of sgm, cfpnet, fusion, auto, "
                                                 "compare, got 'best'"),
        (lambda: DisparityConfig(max_disparity=0), "disparity.max_disparity: expected a positive integer "
                                                   "(pixels) or null, got 0"),
        (lambda: DisparityConfig(depth_range=(5, 1)), "disparity.depth_range: expected [z_min, z_max] in metres "
                                                      "with 0 < z_min < z_max, got (5, 1)"),
        (lambda: DisparityConfig(fusion="yes"), "disparity.fusion: expected true or false, got 'yes'"),
        (lambda: DisparityConfig(method="auto", fallback=False), "disparity.fallback: expected true or null with "
                                                                 "method 'auto' (it always falls back to SGM), "
                                                                 "got False"),
        (lambda: CFPNetParams(on_memory="swap"), "cfpnet.on_memory: expected one of downscale, refuse, got 'swap'"),
        (lambda: PointCloudConfig(min_confidence=2), "pointcloud.min_confidence: expected a number in [0, 1], "
                                                     "'auto' or null, got 2"),
        (lambda: MeshConfig(method="marching"), "mesh.method: expected one of grid, poisson, ball_pivoting, "
                                                "got 'marching'"),
        (lambda: ProcessConfig(square_size=-1), "process.square_size: expected a number > 0 or null, got -1"),
    ]
    for make, message in cases:
        with pytest.raises(ConfigError) as err:
            make()
        assert str(err.value) == message
    # YAML lists become tuples; nested mappings become the matchers' params
    c = DisparityConfig(depth_range=[0.5, 4], sgm={"lr_check": True}, cfpnet={"on_memory": "refuse"})
    assert c.depth_range == (0.5, 4.0) and c.sgm.lr_check and c.cfpnet.on_memory == "refuse"
    assert DepthConfig(z_range=[None, 3]).z_range == (None, 3.0)


def test_cli_flags_override_the_loaded_config(tmp_path: Path) -> None:
    path = _yaml(tmp_path, "stages: [rectify, {disparity: {method: sgm, max_disparity: 64, sgm: {lr_check: true}}}, "
                           "depth, {pointcloud: {voxel_size: 0.01}}]\ncalib_units: mm\n")
    loaded = load_config(path)
    # flags not given (None, or off for on/off switches) leave the file's values alone
    same = apply_flags(loaded, {"method": None, "max_disparity": None, "mesh": False, "ascii_ply": False,
                                "fusion": None, "calib_units": None})
    assert same == loaded
    config = apply_flags(loaded, {"method": "cfpnet", "depth_range": (0.5, 4.0), "device": "cpu",
                                  "fusion": False, "weights": tmp_path / "w.safetensors", "mesh": True,
                                  "ascii_ply": True, "gt_path": tmp_path / "gt.pfm", "subpixel": "none"})
    d = config.pipeline.get("disparity")
    assert d.cfpnet.subpixel == "none" and d.cfpnet.on_memory == "downscale"  # a sub-configuration's field
    with pytest.raises(ConfigError, match="subpixel"):
        apply_flags(loaded, {"subpixel": "parabola"})
    assert d.method == "cfpnet" and d.depth_range == (0.5, 4.0) and d.fusion is False
    assert d.weights == str(tmp_path / "w.safetensors") and d.device == "cpu"
    assert d.max_disparity == 64 and d.sgm.lr_check  # kept from the file
    assert config.pipeline.get("depth").z_range == (0.5, 4.0)
    assert config.pipeline.get("rectify").device is None  # cpu: the rectify stage's default path
    assert config.pipeline.get("pointcloud").voxel_size == 0.01
    assert isinstance(config.pipeline.stages[-1], MeshConfig)  # --mesh adds the mesh stage
    assert config.ascii_ply and config.gt == str(tmp_path / "gt.pfm") and config.calib_units == "mm"
    with pytest.raises(ConfigError, match="disparity.method"):
        apply_flags(loaded, {"method": "nope"})
    # every flag of `stereopipe process` maps to config fields (no option forwarded around the config)
    from stereopipe.cli.process import process

    # (output options that are not configuration: --json, -q, -v)
    flags = {p.name for p in process.params} - {"calib_path", "left", "right", "out_dir", "config_path", "mesh",
                                                 "as_json", "quiet", "verbose"}
    assert flags == set(FLAG_FIELDS)


def test_default_pipeline_config_is_the_standard_flow() -> None:
    config = PipelineConfig.default(method="sgm", mesh=True)
    assert [s.stage for s in config.stages] == ["rectify", "disparity", "depth", "pointcloud", "mesh"]
    assert config.get("pointcloud").min_confidence == "auto"
    assert ProcessConfig().pipeline == PipelineConfig.default()
    assert PipelineConfig.default().override("disparity", method="sgm") == PipelineConfig.default(method="sgm")
    for bad in ("no", "yes", 1, None):  # a truthy "no" added a mesh
        with pytest.raises(ConfigError, match=r"pipeline.mesh: expected true or false, got"):
            PipelineConfig.default(mesh=bad)


def test_config_choices_match_the_stages() -> None:
    """The config module names the stages' choices without importing torch/open3d; they must agree."""
    import inspect

    from stereopipe.matchers import cfpnet as cfpnet_matcher
    from stereopipe.matchers.sgm import MODES
    from stereopipe.mesh import METHODS
    from stereopipe.rectify.maps import INTERPOLATIONS
    from stereopipe.rectify.stage import BACKENDS, RectifyStage

    assert set(SGM_MODES) == set(MODES) and set(MESH_METHODS) == set(METHODS)
    assert set(RECTIFY_INTERPOLATIONS) == set(INTERPOLATIONS) and set(RECTIFY_BACKENDS) == set(BACKENDS)
    assert set(CFPNET_DTYPES) == {*cfpnet_matcher._DTYPES, "auto"}
    # every config field is an argument of the stage / matcher it configures
    cfp_args = set(inspect.signature(cfpnet_matcher.CFPNetMatcher).parameters)
    assert {f.name for f in dataclasses.fields(CFPNetParams)} <= cfp_args
    assert {f.name for f in dataclasses.fields(RectifyConfig)} <= set(inspect.signature(RectifyStage).parameters)


def test_config_module_is_light() -> None:
    """Loading a configuration imports neither torch nor Open3D (the CLI validates before heavy imports)."""
    import subprocess

    code = ("import sys; import stereopipe.config, stereopipe.cli.process; "
            "print(sorted(m for m in ('torch', 'open3d', 'kornia') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_a_config_of_only_top_level_keys_keeps_the_default_stages():
    """``overlap: false`` alone (as README shows it) was refused with "needs a non-empty 'stages' list"."""
    cfg = ProcessConfig.from_dict({"overlap": False, "ascii_ply": True})
    assert cfg.overlap is False and cfg.ascii_ply is True and cfg.pipeline == ProcessConfig().pipeline
    with pytest.raises(ConfigError, match="non-empty 'stages' list"):
        ProcessConfig.from_dict({"stages": []})
