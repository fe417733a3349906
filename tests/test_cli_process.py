"""`stereopipe process` end to end: outputs, report, sequences and bad input."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_main

from cfpnet.data.disparity_io import read_kitti_png, read_pfm
from stereopipe.matchers.select import select_matcher
from tests.conftest import EXAMPLE, data_path

OUTPUTS = [
    "rectified_left.png",
    "rectified_right.png",
    "disparity.pfm",
    "disparity.png",
    "disparity_color.png",
    "depth.npy",
    "depth.png",
    "cloud.ply",
    "report.json",
]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    """The real console entry point in a fresh interpreter."""
    return subprocess.run(
        [sys.executable, "-m", "stereopipe", *map(str, args)], capture_output=True, text=True, timeout=300
    )




def middlebury_calib_values(calib_txt: Path) -> dict[str, float]:
    vals = {}
    for line in calib_txt.read_text().splitlines():
        if "=" in line and "[" not in line:
            k, v = line.split("=")
            vals[k.strip()] = float(v)
        elif line.strip().startswith("cam0"):
            vals["f"] = float(line.split("[")[1].split()[0])
    return vals


@pytest.fixture(scope="module")
def scene_run(tmp_path_factory):
    scene = data_path("middlebury2014_q", "Piano")
    out = tmp_path_factory.mktemp("piano")
    res = run_cli("process", scene / "calib.txt", scene / "im0.png", scene / "im1.png", "-o", out)
    assert res.returncode == 0, res.stderr
    return scene, out, res


def test_process_writes_every_output(scene_run):
    scene, out, res = scene_run
    for name in OUTPUTS:
        assert (out / name).is_file(), f"missing {name}"
    assert not (out / "mesh.ply").exists()  # only with --mesh
    leftovers = [p for p in (*out.iterdir(), *out.parent.iterdir()) if ".staging-" in p.name]
    assert not leftovers, f"staging leftovers: {leftovers}"
    report = json.loads((out / "report.json").read_text())
    # auto takes what the shipped validation records say is best (the learned fusion today) and says why
    _, why = select_matcher("auto")
    assert report["method"] == why.split(":", 1)[0]
    assert report["method_reason"] == why
    assert set(report["timings_s"]) >= {"rectify", "disparity", "depth", "pointcloud"}
    assert 0.5 < report["valid_fraction"] <= 1.0
    baseline_mm = middlebury_calib_values(scene / "calib.txt")["baseline"]
    assert report["calibration"]["baseline_m"] == pytest.approx(baseline_mm / 1000.0, rel=1e-9)
    assert report["versions"]["torch"]

    disp_pfm = read_pfm(out / "disparity.pfm")
    disp_png = read_kitti_png(out / "disparity.png")
    both = np.isfinite(disp_pfm) & np.isfinite(disp_png)
    tiny = both & (disp_pfm < 1 / 256)  # positive disparities below the PNG's step keep its smallest value
    assert np.abs(disp_pfm[both & ~tiny] - disp_png[both & ~tiny]).max() <= 1 / 512 + 1e-6
    assert (disp_png[tiny] == 1 / 256).all()
    depth = np.load(out / "depth.npy")
    assert depth.dtype == np.float32 and depth.shape == disp_pfm.shape
    depth_mm = cv2.imread(str(out / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert depth_mm.dtype == np.uint16
    ok = np.isfinite(depth) & (depth_mm > 0)
    assert np.abs(depth_mm[ok] / 1000.0 - depth[ok]).max() <= 0.0006


def test_process_cloud_median_depth_matches_ground_truth(scene_run):
    import open3d as o3d

    scene, out, _ = scene_run
    c = middlebury_calib_values(scene / "calib.txt")
    gt = read_pfm(scene / "disp0GT.pfm")
    gt_depth_m = c["baseline"] * c["f"] / (gt + c["doffs"]) / 1000.0
    cloud = o3d.io.read_point_cloud(str(out / "cloud.ply"))
    z = np.asarray(cloud.points)[:, 2]
    assert z.size > 10000
    gt_median = float(np.nanmedian(gt_depth_m))
    assert np.median(z) == pytest.approx(gt_median, rel=0.03)
    # per pixel: the written depth map against the ground-truth depth where both exist
    depth = np.load(out / "depth.npy")
    both = np.isfinite(depth) & np.isfinite(gt_depth_m)
    ratio = depth[both] / gt_depth_m[both]
    assert abs(np.median(ratio) - 1) < 0.01


def test_process_bundled_example_and_config(tmp_path, capsys):
    cfg = tmp_path / "pipe.yaml"
    cfg.write_text(
        "stages:\n  - rectify\n  - disparity: {method: sgm}\n  - depth\n  - pointcloud: {voxel_size: 0.004}\n"
        "  - mesh: {}\n"
    )
    res = run_main(capsys, "process", EXAMPLE / "calib.txt", EXAMPLE / "im0.png", EXAMPLE / "im1.png",
                   "-o", tmp_path / "out", "--config", cfg, "--mesh")
    assert res.returncode == 0, res.stderr
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "out" / "mesh.ply"))
    assert len(mesh.triangles) > 1000
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert "mesh" in report["timings_s"] and report["method"] == "sgm"
    bad = tmp_path / "bad.yaml"
    bad.write_text("stages:\n  - rectify\n  - warp: {}\n")
    res = run_main(capsys, "process", EXAMPLE / "calib.txt", EXAMPLE / "im0.png", EXAMPLE / "im1.png",
                   "-o", tmp_path / "out2", "--config", bad)
    assert res.returncode == 1 and "unknown stage type 'warp'" in res.stderr
    assert not (tmp_path / "out2").exists()


def _assert_clean_failure(res: subprocess.CompletedProcess, out: Path, *needles: str) -> None:
    assert res.returncode == 1, (res.returncode, res.stdout, res.stderr)
    lines = [line for line in res.stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1, res.stderr
    assert "Traceback" not in res.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    assert not out.exists() or not any(out.iterdir()), list(out.iterdir())


def test_bad_inputs_give_one_line_and_no_output(tmp_path, capsys):
    def run_cli(*args):
        return run_main(capsys, *args)

    calib, left, right = EXAMPLE / "calib.txt", EXAMPLE / "im0.png", EXAMPLE / "im1.png"
    out = tmp_path / "out"
    _assert_clean_failure(run_cli("process", calib, tmp_path / "nope.png", right, "-o", out), out, "nope.png")
    corrupt = tmp_path / "corrupt.png"
    corrupt.write_bytes(b"\x89PNG garbage")
    _assert_clean_failure(run_cli("process", calib, left, corrupt, "-o", out), out, "corrupt.png")
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), cv2.imread(str(right))[:200, :300])
    _assert_clean_failure(run_cli("process", calib, left, small, "-o", out), out, "same size")
    small_l = tmp_path / "small_l.png"
    cv2.imwrite(str(small_l), cv2.imread(str(left))[:200, :300])
    _assert_clean_failure(run_cli("process", calib, small_l, small, "-o", out), out, "--rescale-calibration")
    text = calib.read_text()
    zero = tmp_path / "zero" / "calib.txt"
    zero.parent.mkdir()
    zero.write_text("\n".join("baseline=0" if "baseline" in ln else ln for ln in text.splitlines()))
    _assert_clean_failure(run_cli("process", zero, left, right, "-o", out), out, "baseline")
    nan = tmp_path / "nan" / "calib.txt"
    nan.parent.mkdir()
    nan.write_text(text.replace("1500", "nan", 1))
    _assert_clean_failure(run_cli("process", nan, left, right, "-o", out), out)
    unknown = tmp_path / "calib.json"
    unknown.write_text('{"hello": 1}')
    _assert_clean_failure(run_cli("process", unknown, left, right, "-o", out), out, "calib.json")
    _assert_clean_failure(
        run_cli("process", calib, left, right, "-o", out, "--depth-range", "5", "1"), out, "--depth-range"
    )
    # a point-cloud range that excludes every point: an empty cloud
    cfg = tmp_path / "empty.yaml"
    cfg.write_text("stages: [rectify, {disparity: {method: sgm}}, depth, {pointcloud: {z_range: [50, 60]}}]\n")
    _assert_clean_failure(run_cli("process", calib, left, right, "-o", out, "--config", cfg), out, "empty")


def test_sequence_skips_a_failing_frame(tmp_path, capsys):
    for side, name in (("L", "im0.png"), ("R", "im1.png")):
        (tmp_path / side).mkdir()
        for i in range(2):
            shutil.copy(EXAMPLE / name, tmp_path / side / f"f{i}.png")
        (tmp_path / side / "f2.png").write_bytes(b"broken")
    out = tmp_path / "out"
    res = run_main(capsys, "process", EXAMPLE / "calib.txt", tmp_path / "L", tmp_path / "R", "-o", out,
                   "--method", "sgm")
    assert res.returncode == 3, res.stderr  # some frames failed (documented status), the others written
    summary = json.loads((out / "report.json").read_text())
    assert [f["status"] for f in summary["frames"]] == ["ok", "ok", "failed"]
    assert "f2.png" in summary["frames"][2]["error"]
    assert (out / "f0" / "cloud.ply").is_file() and (out / "f1" / "disparity.pfm").is_file()
    assert not (out / "f2").exists()
    assert "skipped f2" in res.stderr


def test_config_file_and_flags_meet_in_one_config(tmp_path, capsys):
    """A flag overrides the field of the --config file; an unknown key is named with the known ones;
    --gt metrics are computed by the report, not by the disparity stage."""
    calib, left, right = EXAMPLE / "calib.txt", EXAMPLE / "im0.png", EXAMPLE / "im1.png"
    cfg = tmp_path / "pipe.yaml"
    cfg.write_text("stages: [rectify, {disparity: {method: sgm, max_disparity: 64}}, depth, pointcloud]\n")
    out = tmp_path / "out"
    res = run_main(capsys, "process", calib, left, right, "-o", out, "--config", cfg, "--max-disparity", "128",
                   "--gt", EXAMPLE / "disp0GT.pfm")
    assert res.returncode == 0, res.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["method"] == "sgm"
    assert report["disparity"]["num_disparities"] == 128  # the flag, not the file's 64
    metrics = report["disparity"]["metrics"]
    assert 0 <= metrics["bad-2"] < 0.5 and metrics["epe"] > 0
    bad = tmp_path / "bad.yaml"
    bad.write_text("stages: [rectify, {disparity: {method: sgm, fuson: true}}]\n")
    _assert_clean_failure(
        run_main(capsys, "process", calib, left, right, "-o", tmp_path / "out2", "--config", bad),
        tmp_path / "out2", "stage 'disparity': unknown option 'fuson' (known: method, max_disparity,",
    )


def test_an_unusable_fusion_model_the_user_named_is_an_error(tmp_path):
    """No silent fallback to SGM for a file the user asked for: exit 1, the option named, nothing written."""
    junk = tmp_path / "fusion.safetensors"
    junk.write_bytes(b"\x00" * 32)
    out = tmp_path / "out"
    for extra in (["--method", "fusion", "--fusion-weights", junk], ["--weights", tmp_path / "typo.safetensors"]):
        res = run_cli("process", EXAMPLE / "calib.txt", EXAMPLE / "im0.png", EXAMPLE / "im1.png", "-o", out, *extra)
        assert res.returncode == 1, res.stderr
        assert "Traceback" not in res.stderr and str(extra[-1]) in res.stderr and extra[-2] in res.stderr
        assert not out.exists()
