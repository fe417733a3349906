"""A CLI that talks: warnings on stderr, -q/-v, --json summaries, progress bars, a fast --help."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import pytest
from conftest import data_path, run_main

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "teddy"


@pytest.fixture
def small_pair(tmp_path: Path) -> tuple[Path, Path]:
    paths = []
    for name in ("im0.png", "im1.png"):
        img = cv2.resize(cv2.imread(str(EXAMPLE / name)), None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(tmp_path / name), img)
        paths.append(tmp_path / name)
    return paths[0], paths[1]


def test_json_quiet_and_verbose(tmp_path: Path, capsys, small_pair) -> None:
    left, right = small_pair
    calib = EXAMPLE / "calib.txt"
    res = run_main(capsys, "process", calib, left, right, "-o", tmp_path / "a", "--method", "sgm",
              "--rescale-calibration", "--json", "-q")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)  # only the JSON document on stdout
    frame = doc["frames"][0]
    assert frame["status"] == "ok" and frame["method"] == "sgm" and 0 < frame["valid_fraction"] <= 1
    assert res.stderr == ""  # -q: no warnings, no progress
    res = run_main(capsys, "-v", "process", calib, left, right, "-o", tmp_path / "b", "--method", "sgm",
              "--rescale-calibration")
    assert res.returncode == 0
    assert "measured disparity" in res.stdout
    assert "disparity: " in res.stderr and " s" in res.stderr  # per-stage timings with -v
    res = run_main(capsys, "process", calib, left, right, "-o", tmp_path / "c", "--method", "sgm",
              "--rescale-calibration")
    assert "disparity: " not in res.stderr  # not without -v


def test_warnings_reach_stderr(tmp_path: Path, capsys, small_pair) -> None:
    left, _ = small_pair
    # the same image twice: nothing can be trusted, and the user is told on stderr
    res = run_main(capsys, "process", EXAMPLE / "calib.txt", left, left, "-o", tmp_path / "o", "--method", "sgm",
              "--rescale-calibration")
    warnings = [ln for ln in res.stderr.splitlines() if ln.startswith("stereopipe: warning:")]
    assert warnings and any("identical" in w for w in warnings), res.stderr
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    assert report["warnings"]


def test_eval_json_and_progress(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)  # bars are drawn on terminals only
    res = run_main(capsys, "eval", "--method", "sgm", "-o", tmp_path / "e", EXAMPLE, "--json")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["metrics"] and not doc["errors"]
    assert "eval" in res.stderr and "scene" in res.stderr  # the progress bar


def test_calibrate_json(tmp_path: Path, capsys, monkeypatch) -> None:
    chess = data_path("calibration", "opencv_chessboard_9x6")
    res = run_main(capsys, "calibrate", chess, chess, "--pattern", "9x6", "-o", tmp_path / "q.yaml", "--json")
    assert "chessboard" not in res.stderr  # no bar into a pipe or a log
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    res = run_main(capsys, "calibrate", chess, chess, "--pattern", "9x6", "-o", tmp_path / "c.yaml", "--json")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["rms_stereo_px"] < 1.0 and len(doc["used"]) >= 10 and doc["first_camera"] in ("left", "right")
    assert "chessboard" in res.stderr  # the progress bar


def test_help_imports_no_heavy_module() -> None:
    code = ("import sys\nfrom stereopipe.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('torch', 'open3d', 'kornia', 'plotly', 'rosbags', 'onnx') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"
