"""``stereopipe calibrate`` and ``stereopipe info`` through the real CLI entry point."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import DATA, data_path

from calib.io import load_calibration
from stereopipe.cli import main

CHESS = DATA / "calibration" / "opencv_chessboard_9x6"
ADIRONDACK = DATA / "middlebury2014_q" / "Adirondack" / "calib.txt"


def run(capsys, argv: list[str]) -> tuple[int, str, str]:
    """Run ``stereopipe ARGV``; (exit status, stdout, stderr)."""
    try:
        main(argv)
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_calibrate_real_chessboard_set(capsys, tmp_path: Path):
    data_path(CHESS)
    out_file = tmp_path / "rig" / "calib.yaml"
    code, out, err = run(
        capsys,
        [
            "calibrate",
            str(CHESS / "left*.jpg"),
            str(CHESS / "right*.jpg"),
            "--pattern",
            "9x6",
            "-o",
            str(out_file),
        ],
    )
    assert code == 0, err
    assert "13 of 13 used" in out
    rms = float(re.search(r"RMS reprojection error: ([0-9.]+) px", out).group(1))
    assert rms < 1.0
    baseline = float(re.search(r"baseline: ([0-9.]+) squares", out).group(1))
    assert abs(baseline - 3.34) / 3.34 < 0.02
    calib = load_calibration(out_file)
    assert calib.source_units == "squares"
    assert calib.baseline == pytest.approx(baseline, abs=1e-4)
    assert [p.name for p in out_file.parent.iterdir()] == ["calib.yaml"]  # atomic: no temporary left


def test_calibrate_one_folder_both_sides_metric_opencv_then_info(capsys, tmp_path: Path):
    data_path(CHESS)
    out_file = tmp_path / "calib.xml"
    code, out, err = run(
        capsys,
        ["calibrate", str(CHESS), "--square", "0.025", "--units", "m", "-o", str(out_file)],  # the folder once
    )
    assert code == 0, err
    assert "13 of 13 used" in out and "(opencv format)" in out
    b = float(re.search(r"baseline: ([0-9.e-]+) m", out).group(1))
    assert abs(b - 3.34 * 0.025) / (3.34 * 0.025) < 0.02
    calib = load_calibration(out_file)
    assert calib.source_units == "m" and calib.baseline == pytest.approx(b, rel=1e-4)
    code, out, err = run(capsys, ["info", str(out_file), "--disparity-range", "10", "100"])
    assert code == 0, err
    assert "baseline:" in out and " m " in out and "field of view" in out
    code, out, _ = run(capsys, ["info", str(out_file), "--json"])
    s = json.loads(out)
    assert s["baseline"] == pytest.approx(b, rel=1e-4) and s["units"] == "m"


def test_calibrate_bad_input(capsys, tmp_path: Path):
    blank = tmp_path / "imgs"
    blank.mkdir()
    for name in ("left1.png", "left2.png", "left3.png", "right1.png", "right2.png", "right3.png"):
        cv2.imwrite(str(blank / name), np.full((120, 160), 200, np.uint8))
    out_file = tmp_path / "calib.yaml"
    code, out, err = run(capsys, ["calibrate", str(blank), str(blank), "-o", str(out_file)])
    assert code == 1
    assert err.startswith("stereopipe: error:") and len(err.strip().splitlines()) == 1
    assert "found in only 0 of 3 pairs" in err
    assert not out_file.exists()
    code, _, err = run(capsys, ["calibrate", str(tmp_path / "nothing*.png"), str(blank), "-o", str(out_file)])
    assert code == 1 and "matches no files" in err
    code, _, err = run(capsys, ["calibrate", str(blank / "left*.png"), "-o", str(out_file)])
    assert code == 2 and "give RIGHT_GLOB_OR_DIR too" in err
    code, _, err = run(capsys, ["calibrate", str(blank), str(blank), "--square", "0.02", "-o", str(out_file)])
    assert code == 2 and "--units" in err
    code, _, err = run(
        capsys, ["calibrate", str(blank), str(blank), "--pattern", "nine", "-o", str(out_file)]
    )
    assert code == 2 and "COLSxROWS" in err


def test_info_middlebury(capsys):
    path = data_path(ADIRONDACK)
    code, out, err = run(capsys, ["info", str(path), "--disparity-range", "8", "65"])
    assert code == 0, err
    assert "baseline:     0.1763 m" in out
    assert "doffs 53.271 px" in out
    z_min = 1038.018 * 0.176252 / (65 + 53.271)
    assert f"{z_min:.4g} m" in out
    code, out, _ = run(capsys, ["info", str(path), "--json"])
    s = json.loads(out)
    assert s["depth_range_from"] == "ndisp"
    assert s["depth_range"]["z_min"] == pytest.approx(1038.018 * 0.176252 / (73 + 53.271), rel=1e-9)
    assert s["left"]["cx"] == 322.037 and s["right"]["cx"] == 375.308
    # a size the file overrides is said, not silently dropped
    code, out, err = run(capsys, ["info", str(path), "--image-size", "100x80"])
    assert code == 0 and "image size:   718 x 496 px" in out, (out, err)
    assert "--image-size 100x80 not used" in err and "(718x496)" in err


def test_info_errors_are_one_line(capsys, tmp_path: Path):
    data_path(CHESS)
    code, _, err = run(capsys, ["info", str(CHESS)])
    assert code == 1 and "image size" in err and len(err.strip().splitlines()) == 1
    code, out, err = run(capsys, ["info", str(CHESS), "--image-size", "640x480"])
    assert code == 0 and "squares" in out, err
    junk = tmp_path / "junk.txt"
    junk.write_text("nothing here\n")
    code, _, err = run(capsys, ["info", str(junk)])
    assert code == 1 and "unknown calibration format" in err and str(junk) in err
    code, _, err = run(capsys, ["info", str(tmp_path / "missing.yaml")])
    assert code == 1 and "no such file" in err
    code, _, err = run(capsys, ["info", str(CHESS), "--image-size", "640by480"])
    assert code == 2
