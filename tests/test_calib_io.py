"""Calibration readers and writers on real files (the real data folder) and on files written by the real tools."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import DATA, data_path

from calib.errors import CalibrationError
from calib.io import detect_format, load_calibration, save_calibration
from calib.model import StereoCalibration
from calib.summary import sane_ndisp

CHESS = DATA / "calibration" / "opencv_chessboard_9x6"
MIDDLEBURY = sorted((DATA / "middlebury2014_q").glob("*/calib.txt"))
CALIB_FIXTURES = Path(__file__).resolve().parent / "data" / "calib"


def _hand_parse_middlebury(path: Path) -> dict[str, list[float]]:
    """Independent minimal parse: every number after each key."""
    out = {}
    for line in path.read_text().splitlines():
        if "=" in line:
            key, val = line.split("=", 1)
            out[key.strip()] = [float(v) for v in re.findall(r"[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?", val)]
    return out


# ----------------------------------------------------------------------------- Middlebury / ETH3D (real)


@pytest.mark.parametrize("path", MIDDLEBURY, ids=[p.parent.name for p in MIDDLEBURY])
def test_middlebury_2014_real(path: Path):
    ref = _hand_parse_middlebury(path)
    calib = load_calibration(path)
    assert detect_format(path) == "middlebury"
    f, cx0, cy0 = ref["cam0"][0], ref["cam0"][2], ref["cam0"][5]
    cx1 = ref["cam1"][2]
    B = ref["baseline"][0] / 1000.0
    assert calib.source_units == "mm"
    assert calib.image_size == (int(ref["width"][0]), int(ref["height"][0]))
    assert calib.ndisp == int(ref["ndisp"][0])
    assert calib.baseline == pytest.approx(B, rel=1e-12)
    np.testing.assert_allclose(calib.T, [-B, 0, 0], rtol=1e-12)
    np.testing.assert_array_equal(calib.R, np.eye(3))
    assert calib.K1[0, 0] == f and calib.K1[0, 2] == cx0 and calib.K1[1, 2] == cy0
    assert calib.K2[0, 2] == cx1  # the right camera keeps its own cx
    assert calib.K2[0, 2] - calib.K1[0, 2] == pytest.approx(ref["doffs"][0], abs=2e-3)
    assert calib.is_rectified
    # depth through Q equals Z = f B / (d + doffs) from the file by hand
    d = 40.0
    X = calib.Q @ np.array([cx0 + 10, cy0 + 5, d, 1.0])
    assert X[2] / X[3] == pytest.approx(f * B / (d + ref["doffs"][0]), rel=1e-4)


def test_middlebury_respaced_and_standard_layout_agree():
    respaced = data_path("middlebury2014_q", "MotorcycleE", "calib.txt")
    standard = data_path("middlebury2014_q", "Motorcycle", "calib.txt")
    assert "[ " in respaced.read_text() and "[ " not in standard.read_text()
    a, b = load_calibration(respaced), load_calibration(standard)
    for name in ("K1", "K2", "T", "P1", "P2", "Q"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.image_size == b.image_size and a.ndisp == b.ndisp


def test_eth3d_real_ndisp_kept_but_flagged():
    path = data_path("eth3d", "playground_1l", "calib.txt")
    calib = load_calibration(path)
    assert calib.baseline == pytest.approx(0.0595549, rel=1e-12)
    assert calib.image_size == (941, 490)
    assert calib.ndisp == 941  # ETH3D writes the image width; kept as is
    assert sane_ndisp(calib) is None  # ... and callers are told it makes no sense
    assert calib.K2[0, 2] == calib.K1[0, 2]


def test_middlebury_generated_errors(tmp_path: Path):
    good = (
        "cam0=[100 0 50; 0 100 40; 0 0 1]\ncam1=[100 0 55; 0 100 40; 0 0 1]\n"
        "doffs=5\nbaseline={b}\nwidth=100\nheight=80\n"
    )
    p = tmp_path / "calib.txt"
    p.write_text(good.format(b="0"))
    with pytest.raises(CalibrationError, match=r"calib\.txt.*baseline.*> 0"):
        load_calibration(p)
    p.write_text(good.format(b="nan"))
    with pytest.raises(CalibrationError, match="baseline"):
        load_calibration(p)
    p.write_text(good.format(b="100").replace("0 0 1]\ncam1", "0 1]\ncam1"))
    with pytest.raises(CalibrationError, match="cam0.*3x3"):
        load_calibration(p)
    p.write_text(good.format(b="100").replace("width=100\nheight=80\n", ""))
    with pytest.raises(CalibrationError, match="image size"):
        load_calibration(p)
    assert load_calibration(p, image_size=(100, 80)).image_size == (100, 80)
    p.write_text(good.format(b="100").replace("doffs=5", "doffs=9"))
    with pytest.warns(UserWarning, match="doffs=9.0 differs from cx1 - cx0 = 5"):
        assert "warnings" in load_calibration(p).extra


# ----------------------------------------------------------------------------- OpenCV (real + OpenCV 5.1)


def _fs_mat(path: Path, key: str) -> np.ndarray:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        return fs.getNode(key).mat()
    finally:
        fs.release()


@pytest.mark.parametrize("which", ["folder", "intrinsics.yml", "extrinsics.yml"])
def test_opencv_stereo_calib_pair_real(which: str):
    path = data_path(CHESS if which == "folder" else CHESS / which)
    assert detect_format(path) == "opencv"
    with pytest.raises(CalibrationError, match="image size"):
        load_calibration(path)
    calib = load_calibration(path, image_size=(640, 480))
    np.testing.assert_array_equal(calib.K1, _fs_mat(CHESS / "intrinsics.yml", "M1"))
    np.testing.assert_array_equal(calib.D2, _fs_mat(CHESS / "intrinsics.yml", "D2").ravel())
    np.testing.assert_array_equal(calib.T, _fs_mat(CHESS / "extrinsics.yml", "T").ravel())
    np.testing.assert_array_equal(calib.Q, _fs_mat(CHESS / "extrinsics.yml", "Q"))
    assert calib.D1.size == 14
    assert calib.source_units == "squares"  # stereo_calib ran with square size 1
    assert calib.baseline == pytest.approx(3.34, abs=0.005)  # published |T|
    assert calib.image_size == (640, 480)


def test_opencv_real_pair_with_square_size_to_metres():
    calib_sq = load_calibration(data_path(CHESS), image_size=(640, 480))
    calib_m = load_calibration(CHESS, image_size=(640, 480), units="mm", square_size=25.0)
    np.testing.assert_allclose(calib_m.T, calib_sq.T * 0.025, rtol=1e-15)
    assert calib_m.source_units == "mm"
    # P2 and Q change consistently: depth through Q scales with the unit
    x = np.array([300.0, 200.0, 20.0, 1.0])
    zs, zm = calib_sq.Q @ x, calib_m.Q @ x
    assert zm[2] / zm[3] == pytest.approx(zs[2] / zs[3] * 0.025, rel=1e-12)
    assert calib_m.P2[0, 3] == pytest.approx(calib_sq.P2[0, 3] * 0.025, rel=1e-15)
    with pytest.raises(CalibrationError, match="unit"):
        load_calibration(CHESS, image_size=(640, 480), square_size=25.0)


def _random_rig(seed: int = 0, ncoef: int = 14) -> StereoCalibration:
    rng = np.random.default_rng(seed)
    K1 = np.array([[700 + rng.uniform(-50, 50), 0, 320 + rng.uniform(-9, 9)], [0, 705.0, 241.3], [0, 0, 1]])
    K2 = np.array([[698.0, 0, 318.7 + rng.uniform(-9, 9)], [0, 702.0, 238.9], [0, 0, 1]])
    D1 = np.zeros(ncoef)
    D1[:5] = rng.uniform(-0.2, 0.2, 5) * [1, 0.5, 0.01, 0.01, 0.1]
    D2 = D1[::-1].copy() * 0.5 if ncoef > 5 else D1 * 0.9
    R = cv2.Rodrigues(rng.uniform(-0.03, 0.03, 3))[0]
    T = np.array([-0.12 + rng.uniform(-0.01, 0.01), rng.uniform(-1e-3, 1e-3), rng.uniform(-1e-3, 1e-3)])
    return StereoCalibration(K1=K1, D1=D1, K2=K2, D2=D2, R=R, T=T, image_size=(640, 480))


def test_opencv51_single_file_yaml_and_xml_written_by_filestorage(tmp_path: Path):
    rig = _random_rig(1)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
        rig.K1, rig.D1, rig.K2, rig.D2, (640, 480), rig.R, rig.T.reshape(3, 1)
    )
    for name, kkeys in (("stereo.yml", ("K1", "K2")), ("stereo.xml", ("cameraMatrix1", "cameraMatrix2"))):
        path = tmp_path / name
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", 640)
        fs.write("image_height", 480)
        fs.write(kkeys[0], rig.K1)
        fs.write("D1", rig.D1.reshape(1, -1))
        fs.write(kkeys[1], rig.K2)
        fs.write("D2", rig.D2.reshape(1, -1))
        fs.write("R", rig.R)
        fs.write("T", rig.T.reshape(3, 1))
        for k, v in (("R1", R1), ("R2", R2), ("P1", P1), ("P2", P2), ("Q", Q)):
            fs.write(k, v)
        fs.release()
        text = path.read_text()
        assert text.startswith("%YAML 1.2") or text.startswith("<?xml")  # OpenCV 5's own output
        assert detect_format(path) == "opencv"
        calib = load_calibration(path, units="m")
        assert calib.image_size == (640, 480) and calib.source_units == "m"
        for k in ("K1", "D1", "K2", "D2", "R", "T"):
            np.testing.assert_array_equal(getattr(calib, k), getattr(rig, k), err_msg=f"{name} {k}")
        np.testing.assert_array_equal(calib.P2, P2)
        np.testing.assert_array_equal(calib.Q, Q)


def test_opencv_yaml_1_0_header_and_image_size_key(tmp_path: Path):
    src = data_path(CHESS / "intrinsics.yml").read_text()
    assert src.startswith("%YAML:1.0")
    ext = (CHESS / "extrinsics.yml").read_text().split("---\n", 1)[1]
    one = tmp_path / "all.yml"
    one.write_text(src + ext + "image_size: [ 640, 480 ]\n")
    calib = load_calibration(one)
    assert calib.image_size == (640, 480)
    np.testing.assert_array_equal(calib.K2, _fs_mat(CHESS / "intrinsics.yml", "M2"))


@pytest.mark.parametrize("suffix", [".yml", ".xml"])
def test_opencv_round_trip_lossless(tmp_path: Path, suffix: str):
    rig = _random_rig(2)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
        rig.K1, rig.D1, rig.K2, rig.D2, (640, 480), rig.R, rig.T.reshape(3, 1)
    )
    rig.R1, rig.R2, rig.P1, rig.P2, rig.Q, rig.ndisp = R1, R2, P1, P2, Q, 96
    path = save_calibration(rig, tmp_path / f"rig{suffix}", fmt="opencv")
    back = load_calibration(path)
    for k in ("K1", "D1", "K2", "D2", "R", "T", "R1", "R2", "P1", "P2", "Q"):
        np.testing.assert_array_equal(getattr(back, k), getattr(rig, k), err_msg=k)
    assert back.image_size == rig.image_size and back.ndisp == 96 and back.source_units == "m"
    assert [p.name for p in tmp_path.iterdir()] == [f"rig{suffix}"]  # no temporary left behind


# ----------------------------------------------------------------------------- own schema


def test_stereopipe_yaml_round_trip_lossless(tmp_path: Path):
    rig = _random_rig(3, ncoef=8)
    rig.source_units, rig.ndisp, rig.extra = "mm", 64, {"vmin": 3.5, "note": "x"}
    path = save_calibration(rig, tmp_path / "calib.yaml")
    assert detect_format(path) == "stereopipe"
    back = load_calibration(path)
    for k in ("K1", "D1", "K2", "D2", "R", "T"):
        np.testing.assert_array_equal(getattr(back, k), getattr(rig, k), err_msg=k)
    assert back.R1 is None and back.Q is None
    assert (back.image_size, back.source_units, back.ndisp, back.extra) == ((640, 480), "mm", 64, rig.extra)
    # a second round trip gives the identical file
    again = save_calibration(back, tmp_path / "calib2.yaml")
    strip = [line for line in path.read_text().splitlines() if not line.startswith("source:")]
    assert strip == [line for line in again.read_text().splitlines() if not line.startswith("source:")]


def test_stereopipe_yaml_round_trip_of_real_files(tmp_path: Path):
    for src in (data_path("middlebury2014_q", "Adirondack", "calib.txt"), data_path(CHESS)):
        calib = load_calibration(src, image_size=(640, 480))
        back = load_calibration(save_calibration(calib, tmp_path / "c.yaml"))
        for k in ("K1", "D1", "K2", "D2", "R", "T", "R1", "R2", "P1", "P2", "Q"):
            np.testing.assert_array_equal(getattr(back, k), getattr(calib, k), err_msg=f"{src} {k}")
        assert (back.source_units, back.ndisp, back.image_size) == (
            calib.source_units,
            calib.ndisp,
            calib.image_size,
        )


_OWN = """format: stereopipe-calibration
version: 1
image_size: [640, 480]
left: {K: [[500, 0, 320], [0, 500, 240], [0, 0, 1]], D: []}
right: {K: [[500, 0, 320], [0, 500, 240], [0, 0, 1]], D: [0, 0, 0, 0, 0]}
R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
T: [-0.1, 0, 0]
"""


@pytest.mark.parametrize(
    ("old", "new", "pattern"),
    [
        ("T: [-0.1, 0, 0]", "T: [0, 0, 0]", r"field 'T'.*baseline"),
        ("T: [-0.1, 0, 0]", "T: [-0.1, 0]", r"field 'T'.*3"),
        ("T: [-0.1, 0, 0]\n", "", r"field 'T'.*missing"),
        (
            "[[500, 0, 320], [0, 500, 240], [0, 0, 1]], D: []",
            "[[.nan, 0, 320], [0, 500, 240], [0, 0, 1]], D: []",
            r"field 'left.K'.*NaN",
        ),
        (
            "R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]",
            "R: [[1, 0, 0], [0, 1, 0], [0, 0, -1]]",
            r"field 'R'.*rotation",
        ),
        (
            "R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]",
            "R: [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]",
            r"field 'R'.*rotation",
        ),
        ("version: 1", "version: 7", r"field 'version'"),
        ("image_size: [640, 480]", "imagesize: [640, 480]", r"unknown key.*imagesize"),
        ("D: []", "D: [1, 2, 3]", r"field 'left.D'.*4 or 5"),
    ],
)
def test_stereopipe_yaml_errors_name_file_and_field(tmp_path: Path, old: str, new: str, pattern: str):
    assert old in _OWN
    p = tmp_path / "bad.yaml"
    p.write_text(_OWN.replace(old, new, 1))
    with pytest.raises(CalibrationError, match=pattern) as info:
        load_calibration(p)
    assert str(p) in str(info.value)


def test_unknown_formats_and_missing_files(tmp_path: Path):
    for name, content in (
        ("notes.txt", "hello world\nthis is no calibration\n"),
        ("other.yaml", "foo: 1\nbar: [1, 2]\n"),
        ("list.yaml", "- 1\n- 2\n"),
    ):
        p = tmp_path / name
        p.write_text(content)
        with pytest.raises(CalibrationError, match="unknown calibration format") as info:
            load_calibration(p)
        assert str(p) in str(info.value)
    b = tmp_path / "img.png"
    cv2.imwrite(str(b), np.zeros((4, 4), np.uint8))
    with pytest.raises(CalibrationError, match="binary"):
        load_calibration(b)
    (tmp_path / "empty.yaml").write_text("")
    with pytest.raises(CalibrationError, match="empty"):
        load_calibration(tmp_path / "empty.yaml")
    with pytest.raises(CalibrationError, match="no such file"):
        load_calibration(tmp_path / "missing.yaml")
    (tmp_path / "broken.yaml").write_text("format: stereopipe-calibration\nleft: [1, 2\n")
    with pytest.raises(CalibrationError, match="not valid YAML"):
        load_calibration(tmp_path / "broken.yaml")
    with pytest.raises(CalibrationError, match="which calibration file"):
        load_calibration(tmp_path)


# ----------------------------------------------------------------------------- ROS camera_info pair


def _ros_yaml(name: str, K, D, R, P, size=(640, 480), fmt: str = "{!r}") -> str:
    """A camera_info YAML as ROS camera_calibration_parsers writes it (one camera per file)."""

    def mat(key: str, rows: int, cols: int, data) -> str:
        vals = ", ".join(fmt.format(float(v)) for v in np.asarray(data).ravel())
        return f"{key}:\n  rows: {rows}\n  cols: {cols}\n  data: [{vals}]\n"

    return (
        f"image_width: {size[0]}\nimage_height: {size[1]}\ncamera_name: {name}\n"
        + mat("camera_matrix", 3, 3, K)
        + "distortion_model: plumb_bob\n"
        + mat("distortion_coefficients", 1, 5, D)
        + mat("rectification_matrix", 3, 3, R)
        + mat("projection_matrix", 3, 4, P)
    )


def _write_ros_pair(folder: Path, rig: StereoCalibration, fmt: str = "{!r}") -> None:
    R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(
        rig.K1,
        rig.D1,
        rig.K2,
        rig.D2,
        rig.image_size,
        rig.R,
        rig.T.reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY,
        alpha=0,
    )
    folder.mkdir(exist_ok=True)
    (folder / "left.yaml").write_text(_ros_yaml("narrow_stereo/left", rig.K1, rig.D1, R1, P1, fmt=fmt))
    (folder / "right.yaml").write_text(_ros_yaml("narrow_stereo/right", rig.K2, rig.D2, R2, P2, fmt=fmt))


def test_ros_camera_info_pair(tmp_path: Path):
    rig = _random_rig(4, ncoef=5)
    _write_ros_pair(tmp_path / "ros", rig)
    for path in (tmp_path / "ros", tmp_path / "ros" / "left.yaml", tmp_path / "ros" / "right.yaml"):
        assert detect_format(path) == "ros"
        calib = load_calibration(path)
        np.testing.assert_array_equal(calib.K1, rig.K1)
        np.testing.assert_array_equal(calib.D2, rig.D2)
        np.testing.assert_allclose(calib.R, rig.R, atol=1e-12)
        np.testing.assert_allclose(calib.T, rig.T, atol=1e-12)
        assert calib.baseline == pytest.approx(rig.baseline, rel=1e-12)
        assert calib.image_size == (640, 480) and calib.source_units == "m"
        assert calib.P2[0, 3] == pytest.approx(-calib.P2[0, 0] * calib.baseline, rel=1e-9)


def test_ros_camera_info_six_decimals_as_python_calibrator_writes(tmp_path: Path):
    rig = _random_rig(5, ncoef=5)
    _write_ros_pair(tmp_path / "ros", rig, fmt="{:8f}")
    calib = load_calibration(tmp_path / "ros")
    np.testing.assert_allclose(calib.T, rig.T, atol=2e-5)
    np.testing.assert_allclose(calib.R, rig.R, atol=2e-5)


def test_ros_errors(tmp_path: Path):
    rig = _random_rig(6, ncoef=5)
    _write_ros_pair(tmp_path / "ros", rig)
    (tmp_path / "ros" / "right.yaml").unlink()
    with pytest.raises(CalibrationError, match="right.yaml is missing"):
        load_calibration(tmp_path / "ros" / "left.yaml")
    single = tmp_path / "cam.yaml"
    single.write_text((tmp_path / "ros" / "left.yaml").read_text())
    with pytest.raises(CalibrationError, match="one camera"):
        load_calibration(single)
    _write_ros_pair(tmp_path / "fish", rig)
    right = tmp_path / "fish" / "right.yaml"
    right.write_text(right.read_text().replace("plumb_bob", "equidistant"))
    with pytest.raises(CalibrationError, match="equidistant.*not supported"):
        load_calibration(tmp_path / "fish")
    for i, cam in ((0, "right"), (5, "left")):  # fx' or fy' of P zero: said so (it was "T contains NaN")
        _write_ros_pair(tmp_path / f"p{i}{cam}", rig)
        f = tmp_path / f"p{i}{cam}" / f"{cam}.yaml"
        text = f.read_text()
        j = text.index("data: [", text.index("projection_matrix")) + len("data: [")
        values = text[j:text.index("]", j)].split(", ")
        values[i] = "0.0"
        f.write_text(text[:j] + ", ".join(values) + text[text.index("]", j):])
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no division-by-zero RuntimeWarning on the way
            with pytest.raises(CalibrationError, match=rf"{cam}.yaml: field 'projection_matrix': P\[0,0\] and "
                                                       r"P\[1,1\] \(the rectified camera's fx, fy\) must be positive"):
                load_calibration(tmp_path / f"p{i}{cam}")


# ----------------------------------------------------------------------------- KITTI

# calib_cam_to_cam.txt of KITTI raw 2011_09_26 (published values, real key names; cameras 00 and 01
# rectified entries and the unrectified blocks as in the original file layout).
KITTI_CAM_TO_CAM = (CALIB_FIXTURES / "kitti_calib_cam_to_cam.txt").read_text()

# per-frame calib/000000.txt (object benchmark layout: P0..P3, R0_rect, Tr_velo_to_cam, Tr_imu_to_velo)
KITTI_PER_FRAME = (CALIB_FIXTURES / "kitti_calib_000000.txt").read_text()

# P_i = K [I | t_i]: t_x = (P[0,3] - cx * P[2,3]) / fx; baseline = t_x(P2) - t_x(P3), metres
B_23 = (4.485728e01 - 6.095593e02 * 2.745884e-03) / 7.215377e02 - (
    -3.395242e02 - 6.095593e02 * 2.729905e-03
) / 7.215377e02
B_01 = 3.875744e02 / 7.215377e02


def test_kitti_cam_to_cam(tmp_path: Path):
    p = tmp_path / "calib_cam_to_cam.txt"
    p.write_text(KITTI_CAM_TO_CAM)
    assert detect_format(p) == "kitti"
    calib = load_calibration(p)
    assert calib.baseline == pytest.approx(B_23, rel=1e-12) and calib.baseline == pytest.approx(
        0.5327, abs=1e-4
    )
    assert calib.image_size == (1242, 375)
    assert calib.is_rectified and calib.source_units == "m"
    np.testing.assert_array_equal(calib.K1, [[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]])
    np.testing.assert_allclose(calib.T, [-B_23, 0, 0], rtol=1e-12)
    grey = load_calibration(p, cameras="00/01")
    assert grey.baseline == pytest.approx(B_01, rel=1e-12)
    with pytest.raises(CalibrationError, match="camera pair"):
        load_calibration(p, cameras="02")
    with pytest.raises(CalibrationError, match="> 0"):
        load_calibration(p, cameras="03/02")


def test_kitti_per_frame(tmp_path: Path):
    p = tmp_path / "000000.txt"
    p.write_text(KITTI_PER_FRAME)
    assert detect_format(p) == "kitti"
    with pytest.raises(CalibrationError, match="image size"):
        load_calibration(p)
    calib = load_calibration(p, image_size=(1242, 375))
    assert calib.baseline == pytest.approx(B_23, rel=1e-12)
    assert load_calibration(p, image_size=(1242, 375), cameras="0/1").baseline == pytest.approx(
        B_01, rel=1e-12
    )
    p.write_text(KITTI_PER_FRAME.replace("P3: 7.215377000000e+02", "P3: nan"))
    with pytest.raises(CalibrationError, match="P3.*NaN"):
        load_calibration(p, image_size=(1242, 375))


# ----------------------------------------------------------------------------- Kalibr

KALIBR = """cam0:
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
  distortion_model: radtan
  intrinsics: [458.654, 457.296, 367.215, 248.375]
  resolution: [752, 480]
  rostopic: /cam0/image_raw
cam1:
  T_cn_cnm1:
  - [0.9999972564778, 0.0023161838, 0.0003760, -0.1101]
  cam_overlaps: [0]
  camera_model: pinhole
  distortion_coeffs: [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05]
  distortion_model: radtan
  intrinsics: [457.587, 456.134, 379.999, 255.238]
  resolution: [752, 480]
  rostopic: /cam1/image_raw
"""


def _kalibr_text(R: np.ndarray, t: np.ndarray, cam1_model: str = "pinhole", dist: str = "radtan") -> str:
    rows = np.hstack([R, t.reshape(3, 1)])
    T_lines = "".join(f"  - [{', '.join(repr(float(v)) for v in row)}]\n" for row in rows)
    T_lines += "  - [0.0, 0.0, 0.0, 1.0]\n"
    head, tail = KALIBR.split("  - [0.9999972564778, 0.0023161838, 0.0003760, -0.1101]\n")
    tail = tail.replace(
        "camera_model: pinhole\n  distortion_coeffs: [-0.28368365",
        f"camera_model: {cam1_model}\n  distortion_coeffs: [-0.28368365",
    )
    tail = tail.replace(
        "distortion_model: radtan\n  intrinsics: [457.587",
        f"distortion_model: {dist}\n  intrinsics: [457.587",
    )
    return head + T_lines + tail


def test_kalibr_camchain(tmp_path: Path):
    R = cv2.Rodrigues(np.array([0.004, -0.02, 0.0025]))[0]
    t = np.array([-0.110073808127187, 0.000399121547014, -0.000853702503357])
    p = tmp_path / "camchain-imucam.yaml"
    p.write_text(_kalibr_text(R, t))
    assert detect_format(p) == "kalibr"
    calib = load_calibration(p)
    np.testing.assert_array_equal(calib.R, R)  # T_cn_cnm1 maps cam0 into cam1: it is OpenCV's R, T
    np.testing.assert_array_equal(calib.T, t)
    np.testing.assert_array_equal(calib.K1, [[458.654, 0, 367.215], [0, 457.296, 248.375], [0, 0, 1]])
    np.testing.assert_array_equal(calib.D1, [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05])
    assert calib.image_size == (752, 480) and calib.source_units == "m"
    assert load_calibration(tmp_path).baseline == calib.baseline  # folder with one camchain


@pytest.mark.parametrize(
    ("model", "dist", "pattern"),
    [
        ("pinhole", "equidistant", r"cam1.distortion_model.*equidistant.*not supported"),
        ("omni", "radtan", r"cam1.camera_model.*omni.*not supported"),
    ],
)
def test_kalibr_unsupported_models(tmp_path: Path, model: str, dist: str, pattern: str):
    p = tmp_path / "camchain.yaml"
    p.write_text(_kalibr_text(np.eye(3), np.array([-0.1, 0, 0]), model, dist))
    with pytest.raises(CalibrationError, match=pattern):
        load_calibration(p)


def test_kalibr_resolution_mismatch_names_both_sizes(tmp_path: Path):
    p = tmp_path / "camchain.yaml"
    text = _kalibr_text(np.eye(3), np.array([-0.1, 0, 0]))
    head, sep, tail = text.partition("cam1:")
    p.write_text(head + sep + tail.replace("resolution: [752, 480]", "resolution: [640, 480]"))
    with pytest.raises(CalibrationError, match=r"resolution 640 x 480 differs from cam0's 752 x 480"):
        load_calibration(p)


# ----------------------------------------------------------------------------- more OpenCV details


def test_pyyaml_fallback_reads_opencv_yaml_like_filestorage():
    from calib.formats.structured import parse_yaml, read_filestorage

    for name in ("intrinsics.yml", "extrinsics.yml"):
        path = data_path(CHESS / name)
        via_yaml = parse_yaml(path.read_text(), str(path))
        via_cv2 = read_filestorage(path.read_text())
        assert set(via_yaml) == set(via_cv2)
        for key in via_cv2:
            np.testing.assert_array_equal(via_yaml[key], via_cv2[key], err_msg=f"{name} {key}")


def test_an_oversized_calibration_is_refused_before_parsing(tmp_path: Path):
    """A calibration is a few KB; a hostile multi-megabyte YAML took 85 s to parse and reject before the
    cap (now refused from its size, and the largest accepted one parses with libyaml in seconds)."""
    from calib.formats._common import MAX_CALIBRATION_BYTES

    big = tmp_path / "calib.yaml"
    big.write_text("a: [" + ",".join(["1.0"] * (MAX_CALIBRATION_BYTES // 4 + 10)) + "]\n")
    with pytest.raises(CalibrationError, match=rf"more than the {MAX_CALIBRATION_BYTES} bytes a calibration file"):
        load_calibration(big)  # from its size, before reading
    ok = tmp_path / "ok.yaml"
    ok.write_text("a: [" + ",".join(["1.0"] * (MAX_CALIBRATION_BYTES // 8)) + "]\n")  # half the cap
    with pytest.raises(CalibrationError, match="unknown calibration format"):
        load_calibration(ok)


def _write_opencv_stereo(path: Path, rig: StereoCalibration, **override: np.ndarray) -> Path:
    """An OpenCV stereo_calib-style FileStorage file of ``rig`` (M1 D1 M2 D2 R T), with fields overridden."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fields = {"M1": rig.K1, "D1": rig.D1.reshape(1, -1), "M2": rig.K2, "D2": rig.D2.reshape(1, -1), "R": rig.R,
              "T": rig.T.reshape(3, 1)}  # fmt: skip
    for key, value in {**fields, **override}.items():
        fs.write(key, value)
    fs.release()
    return path


def test_opencv_rodrigues_r_and_missing_partner(tmp_path: Path):
    rig = _random_rig(7, ncoef=5)
    path = _write_opencv_stereo(tmp_path / "stereo.yml", rig, R=cv2.Rodrigues(rig.R)[0])
    calib = load_calibration(path, image_size=(640, 480), units="mm")
    np.testing.assert_allclose(calib.R, rig.R, atol=1e-12)
    np.testing.assert_allclose(calib.T, rig.T * 1e-3, rtol=1e-15)
    only_extr = tmp_path / "pair" / "extrinsics.yml"
    only_extr.parent.mkdir()
    fs = cv2.FileStorage(str(only_extr), cv2.FILE_STORAGE_WRITE)
    fs.write("R", rig.R)
    fs.write("T", rig.T.reshape(3, 1))
    fs.release()
    with pytest.raises(CalibrationError, match=r"extrinsics\.yml.*K1.*no intrinsics file"):
        load_calibration(only_extr, image_size=(640, 480))


def test_negative_and_degenerate_baselines(tmp_path: Path):
    p = tmp_path / "calib.txt"
    p.write_text(
        "cam0=[100 0 50; 0 100 40; 0 0 1]\ncam1=[100 0 50; 0 100 40; 0 0 1]\nbaseline=-60\n"
        "width=100\nheight=80\n"
    )
    with pytest.raises(CalibrationError, match=r"baseline.*> 0"):
        load_calibration(p)
    rig = _random_rig(8, ncoef=5)
    path = _write_opencv_stereo(tmp_path / "zero.yml", rig, T=np.zeros((3, 1)))
    with pytest.raises(CalibrationError, match=r"zero\.yml.*field 'T'.*baseline"):
        load_calibration(path, image_size=(640, 480))


def test_stereopipe_yaml_hand_written_in_mm(tmp_path: Path):
    p = tmp_path / "mm.yaml"
    p.write_text(_OWN.replace("T: [-0.1, 0, 0]", "T: [-120.5, 0, 0]\ntranslation_units: mm"))
    calib = load_calibration(p)
    np.testing.assert_allclose(calib.T, [-0.1205, 0, 0], rtol=1e-15)
    assert calib.source_units == "mm"
    p.write_text(_OWN.replace("T: [-0.1, 0, 0]", "T: [-1, 0, 0]\ntranslation_units: furlong"))
    with pytest.raises(CalibrationError, match="translation_units.*unknown length unit"):
        load_calibration(p)


def test_opencv51_stereo_calib_pair_written_like_the_sample(tmp_path: Path):
    """intrinsics.yml + extrinsics.yml as OpenCV's stereo_calib sample writes them, by OpenCV 5.1 itself."""
    rig = _random_rig(9, ncoef=8)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
        rig.K1, rig.D1, rig.K2, rig.D2, (640, 480), rig.R, rig.T.reshape(3, 1), alpha=-1
    )
    fs = cv2.FileStorage(str(tmp_path / "intrinsics.yml"), cv2.FILE_STORAGE_WRITE)
    for key, value in (
        ("M1", rig.K1),
        ("D1", rig.D1.reshape(1, -1)),
        ("M2", rig.K2),
        ("D2", rig.D2.reshape(1, -1)),
    ):
        fs.write(key, value)
    fs.release()
    fs = cv2.FileStorage(str(tmp_path / "extrinsics.yml"), cv2.FILE_STORAGE_WRITE)
    for key, value in (
        ("R", rig.R),
        ("T", rig.T.reshape(3, 1)),
        ("R1", R1),
        ("R2", R2),
        ("P1", P1),
        ("P2", P2),
        ("Q", Q),
    ):
        fs.write(key, value)
    fs.release()
    assert (tmp_path / "intrinsics.yml").read_text().startswith("%YAML 1.2")
    for path in (tmp_path, tmp_path / "intrinsics.yml", tmp_path / "extrinsics.yml"):
        calib = load_calibration(path, image_size=(640, 480))
        for k in ("K1", "D1", "K2", "D2", "R", "T"):
            np.testing.assert_array_equal(getattr(calib, k), getattr(rig, k), err_msg=f"{path.name} {k}")
        np.testing.assert_array_equal(calib.Q, Q)
        assert calib.source_units == "squares"


def test_kitti_cam_to_cam_raw_unrectified(tmp_path: Path):
    p = tmp_path / "calib_cam_to_cam.txt"
    p.write_text(KITTI_CAM_TO_CAM)
    raw = load_calibration(p, kitti_raw=True)
    assert not raw.is_rectified and raw.image_size == (1392, 512)
    np.testing.assert_array_equal(
        raw.K1, np.array([9.597910e02, 0, 6.960217e02, 0, 9.569251e02, 2.241806e02, 0, 0, 1]).reshape(3, 3)
    )
    np.testing.assert_array_equal(
        raw.D2, [-3.639558e-01, 1.788651e-01, 6.029694e-04, -3.922424e-04, -5.382460e-02]
    )
    # cam 2 and 3 are each given relative to cam 0: X_i = R_i X_0 + T_i
    X0 = np.array([1.0, -0.5, 12.0])
    R2 = np.array(
        [
            9.999758e-01,
            -5.267463e-03,
            -4.552439e-03,
            5.251945e-03,
            9.999804e-01,
            -3.413835e-03,
            4.570332e-03,
            3.389843e-03,
            9.999838e-01,
        ]
    ).reshape(3, 3)
    R3 = np.array(
        [
            9.995599e-01,
            1.699522e-02,
            -2.431313e-02,
            -1.704422e-02,
            9.998531e-01,
            -1.809756e-03,
            2.427880e-02,
            2.223358e-03,
            9.997028e-01,
        ]
    ).reshape(3, 3)
    X2 = R2 @ X0 + [5.956621e-02, 2.900141e-04, 2.577209e-03]
    X3 = R3 @ X0 + [-4.731050e-01, 5.551470e-03, -5.250882e-03]
    np.testing.assert_allclose(raw.R @ X2 + raw.T, X3, atol=1e-5)
    assert raw.baseline == pytest.approx(0.5327, abs=2e-3)
    p2 = tmp_path / "000000.txt"
    p2.write_text(KITTI_PER_FRAME)
    with pytest.raises(CalibrationError, match="K_02"):
        load_calibration(p2, image_size=(1242, 375), kitti_raw=True)
