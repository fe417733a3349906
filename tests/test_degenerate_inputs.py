"""Inputs a hostile-input pass found crashing (2026-12-18): each now gives a clear error or a valid output."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cfpnet.data.disparity_io import read_npy
from cfpnet.errors import DatasetError
from stereopipe.htmlreport.figures import histogram_figure
from tests.conftest import EXAMPLE, run_main

CALIB = """format: stereopipe-calibration
version: 1
image_size: [450, 375]
translation_units: m
left:
  K: [[{f}, 0, 199], [0, {f}, 187], [0, 0, 1]]
  D: {d}
right:
  K: [[1500, 0, 251], [0, 1500, 187], [0, 0, 1]]
  D: [0, 0, 0, 0, 0]
R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
T: [-0.08, 0, 0]
ndisp: 64
"""


def example_calib_with(folder: Path, key: str, value: str) -> Path:
    """The bundled scene's calib.txt with ``key=value`` in place of its own line, written into ``folder``."""
    path = folder / "calib.txt"
    path.write_text("\n".join(line if not line.startswith(f"{key}=") else f"{key}={value}"
                              for line in (EXAMPLE / "calib.txt").read_text().splitlines()))
    return path


@pytest.mark.parametrize("f, d", [("1e308", "[0, 0, 0, 0, 0]"), ("1e-308", "[0, 0, 0, 0, 0]"),
                                  ("1500", "[1e300, 1e300, 0, 0, 0]"), ("1500", "[0, 0, 5, 5, 0]")])
def test_a_calibration_whose_rectification_is_not_finite_is_refused(f, d, tmp_path: Path, capsys) -> None:
    """Used to end in ``ValueError: cannot convert float NaN to integer`` inside stereo_rectify."""
    calib = tmp_path / "calib.yaml"
    calib.write_text(CALIB.format(f=f, d=d))
    out = tmp_path / "out"
    res = run_main(capsys, "process", calib, EXAMPLE / "im0.png", EXAMPLE / "im1.png", "-o", out, "--method", "sgm")
    assert res.returncode == 1 and "rectification is degenerate" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr and "encountered" not in res.stderr  # no numpy warnings either
    assert not out.exists()


@pytest.mark.parametrize("values", [[1e10] * 5 + [1e10 + 1], [5.0] * 10, [1.7e308, 1.6e308, -1.7e308],
                                    [], [np.nan, np.inf]])
def test_depth_histograms_of_extreme_or_constant_maps(values: list[float]) -> None:
    """``np.histogram`` used to raise "Too many bins for data range" on depths of 1e10 m and more."""
    with np.errstate(all="raise"):
        fig = histogram_figure(np.array(values, dtype=np.float64), "depth", "m")
    assert isinstance(fig, dict) and fig


@pytest.mark.parametrize("shape", [(-5, 10), (-5, -5)])
def test_npy_with_a_negative_shape_is_a_dataset_error(shape: tuple[int, int], tmp_path: Path) -> None:
    """Used to end in a reshape ValueError (``process --gt`` / ``eval`` ground truth)."""
    path = tmp_path / "gt.npy"
    with open(path, "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, {"descr": "<f4", "fortran_order": False, "shape": shape})
        fh.write(b"\0" * 400)
    with pytest.raises(DatasetError, match="negative shape"):
        read_npy(path)


def test_a_baseline_of_a_picometre_is_refused(tmp_path: Path, capsys) -> None:
    """``T: [-1e-12, 0, 0]`` (or a chessboard calibration of the same images twice) used to pass, and
    ``process`` then reported a median depth of 0.000 m."""
    calib = tmp_path / "calib.yaml"
    calib.write_text(CALIB.format(f="1500", d="[0, 0, 0, 0, 0]").replace("T: [-0.08, 0, 0]", "T: [-1e-12, 0, 0]"))
    res = run_main(capsys, "info", calib)
    assert res.returncode == 1 and "the two cameras coincide" in res.stderr and "1e-12" in res.stderr, res.stderr


def test_a_key_given_twice_is_an_error(tmp_path: Path, capsys) -> None:
    """Which value holds was a guess (the last one, silently): two baselines mean two depth scales."""
    midd = tmp_path / "calib.txt"
    text = (EXAMPLE / "calib.txt").read_text()
    midd.write_text(text + "baseline=1\n")
    res = run_main(capsys, "info", midd)
    assert res.returncode == 1 and "'baseline' is given twice" in res.stderr, res.stderr
    yml = tmp_path / "calib.yaml"
    yml.write_text(CALIB.format(f="1500", d="[0, 0, 0, 0, 0]") + "ndisp: 32\n")
    res = run_main(capsys, "info", yml)
    assert res.returncode == 1 and "duplicate key 'ndisp'" in res.stderr, res.stderr


def test_a_doffs_that_disagrees_with_the_principal_points_is_shown(tmp_path: Path, capsys) -> None:
    midd = example_calib_with(tmp_path, "doffs", "1e30")
    res = run_main(capsys, "info", midd)
    assert res.returncode == 0 and "doffs=1e+30 differs from cx1 - cx0" in res.stderr, res.stderr


def test_a_depth_range_behind_the_zero_disparity_plane_says_only_sgm_searches_there(tmp_path: Path, capsys) -> None:
    """Teddy's doffs puts 100-200 m at -52..-37 px: the network cannot search there (it said
    "max_disparity must be a positive number of pixels, got -36")."""
    args = ("process", EXAMPLE / "calib.txt", EXAMPLE / "im0.png", EXAMPLE / "im1.png", "--depth-range", "100", "200")
    res = run_main(capsys, *args, "-o", tmp_path / "a", "--method", "cfpnet")
    assert res.returncode == 1 and "all below 0 px, where only SGM searches" in res.stderr, res.stderr
    assert not (tmp_path / "a").exists()
    res = run_main(capsys, "process", EXAMPLE / "calib.txt", EXAMPLE / "im0.png", EXAMPLE / "im1.png",
                   "--depth-range", "0.001", "0.002", "-o", tmp_path / "b", "--method", "sgm")
    assert res.returncode == 1 and "px of minimum disparity + 224 disparities" in res.stderr, res.stderr


@pytest.mark.parametrize("size, message", [("[450.5, 375]", "whole numbers of pixels, got 450.5 x 375"),
                                           ("[true, 375]", "expected two whole numbers of pixels")])
def test_an_image_size_that_is_not_whole_pixels_is_refused(size: str, message: str, tmp_path: Path, capsys) -> None:
    """450.5 used to be rounded and ``true`` read as 1 px."""
    calib = tmp_path / "calib.yaml"
    calib.write_text(CALIB.format(f="1500", d="[0, 0, 0, 0, 0]").replace("[450, 375]", size))
    res = run_main(capsys, "info", calib)
    assert res.returncode == 1 and message in res.stderr, res.stderr


def test_a_warning_is_shown_once(tmp_path: Path, capsys) -> None:
    """SGM's range warning reached stderr twice: as it happened and again from the run's summary."""
    calib = example_calib_with(tmp_path, "ndisp", "1000000000")
    args = ("process", calib, EXAMPLE / "im0.png", EXAMPLE / "im1.png", "--method", "sgm")
    res = run_main(capsys, *args, "-o", tmp_path / "a")
    assert res.returncode == 0 and res.stderr.count("calibration ndisp = 1000000000") == 1, res.stderr
    res = run_main(capsys, *args, "-o", tmp_path / "b", "-q")
    assert res.returncode == 0 and "warning" not in res.stderr, res.stderr


def test_a_ball_pivoting_radius_far_beyond_the_point_spacing_is_refused(tmp_path: Path, capsys) -> None:
    """``radii: [1000.0]`` ran for more than ten minutes (every pivot visits every point)."""
    cfg = tmp_path / "bp.yaml"
    cfg.write_text("stages: [rectify, {disparity: {method: sgm}}, depth, pointcloud, "
                   "{mesh: {method: ball_pivoting, radii: [1000.0]}}]\n")
    res = run_main(capsys, "process", EXAMPLE / "calib.txt", EXAMPLE / "im0.png", EXAMPLE / "im1.png",
                   "--config", cfg, "-o", tmp_path / "out")
    assert res.returncode == 1 and "times the cloud's mean point spacing" in res.stderr, res.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("dt, message", [("u", "8-bit unsigned integers"), ("zz", "unknown matrix element type")])
def test_an_opencv_matrix_type_that_cannot_hold_a_calibration_is_refused(dt: str, message: str, tmp_path: Path,
                                                                         capsys) -> None:
    """``dt: u`` made OpenCV read a focal length of 533.98 px as 21 and the run went on (exit 0)."""
    import cv2

    path = tmp_path / "stereo.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    K = np.array([[533.98, 0, 328.4], [0, 528.7, 236.8], [0, 0, 1]])
    for name, value in (("M1", K), ("D1", np.zeros((1, 5))), ("M2", K), ("D2", np.zeros((1, 5))),
                        ("R", np.eye(3)), ("T", np.array([[-0.1], [0.0], [0.0]]))):
        fs.write(name, value)
    fs.release()
    res = run_main(capsys, "info", path, "--image-size", "640x480")
    assert res.returncode == 0, res.stderr  # the file as OpenCV wrote it
    path.write_text(path.read_text().replace("dt: d", f"dt: {dt}", 1))
    res = run_main(capsys, "info", path, "--image-size", "640x480")
    assert res.returncode == 1 and message in res.stderr, res.stderr


@pytest.mark.parametrize("flags, message", [(("-q", "-v"), "contradict each other"),
                                            (("--method", "sgm", "--fusion"), "--method sgm has no network")])
def test_flags_that_contradict_each_other_are_a_usage_error(flags, message, tmp_path: Path, capsys) -> None:
    """Both used to be accepted without comment (the last -q/-v won; --fusion was ignored)."""
    res = run_main(capsys, "process", EXAMPLE / "calib.txt", EXAMPLE / "im0.png", EXAMPLE / "im1.png",
                   "-o", tmp_path / "out", *flags)
    assert res.returncode == 2 and message in res.stderr, res.stderr
    assert not (tmp_path / "out").exists()


def test_a_frame_given_a_path_instead_of_a_calibration_says_so() -> None:
    """``StereoFrame(L, R, "calib.txt")`` failed later with "'str' object has no attribute 'source_units'"."""
    from stereopipe import StereoFrame
    from stereopipe.errors import InputError

    img = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(InputError, match="expected a calib.model.StereoCalibration .*got str"):
        StereoFrame(img, img.copy(), "calib.txt")  # type: ignore[arg-type]
