"""``stereopipe process-bag`` on ROS 1, ROS 2 sqlite3 and ROS 2 MCAP bags that the tests write with rosbags:
encodings, CompressedImage, synchronisation by stamp, camera_info calibration, bad messages."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from tests.conftest import EXAMPLE

rosbags = pytest.importorskip("rosbags", reason="the ros extra (rosbags) is not installed")

from conftest import run_main  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from cfpnet.data.disparity_io import read_pfm  # noqa: E402

SIZE = (225, 188)  # the bundled pair at half size: fast SGM
T0 = 1_699_999_999
LEFT, RIGHT = "/stereo/left/image_raw", "/stereo/right/image_raw"
LEFT_INFO, RIGHT_INFO = "/stereo/left/camera_info", "/stereo/right/camera_info"
FLAGS = ("--method", "sgm", "--max-disparity", "48")


# ----------------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def pair() -> tuple[np.ndarray, np.ndarray]:
    """The bundled pair, downscaled, as RGB."""
    out = []
    for name in ("im0.png", "im1.png"):
        bgr = cv2.resize(cv2.imread(str(EXAMPLE / name)), SIZE, interpolation=cv2.INTER_AREA)
        out.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    return out[0], out[1]


@pytest.fixture(scope="module")
def rig_infos() -> tuple[dict[str, Any], dict[str, Any]]:
    """camera_info fields (K D R P, size) of the bundled pair's already rectified rig at SIZE."""
    from calib.io import load_calibration

    calib = load_calibration(EXAMPLE / "calib.txt").scaled(SIZE)
    B = calib.baseline
    P1 = np.hstack([calib.K1, np.zeros((3, 1))])
    P2 = np.hstack([calib.K2, [[-calib.K2[0, 0] * B], [0], [0]]])
    return (_info(calib.K1, np.zeros(5), np.eye(3), P1), _info(calib.K2, np.zeros(5), np.eye(3), P2))


def _info(K: np.ndarray, D: np.ndarray, R: np.ndarray, P: np.ndarray, size: tuple[int, int] = SIZE) -> dict:
    return {"K": np.asarray(K, float), "D": np.asarray(D, float), "R": np.asarray(R, float),
            "P": np.asarray(P, float), "size": size}


def _write_yaml(path: Path, name: str, info: dict[str, Any]) -> None:
    def mat(key: str, rows: int, cols: int, data: np.ndarray) -> str:
        return f"{key}:\n  rows: {rows}\n  cols: {cols}\n  data: [{', '.join(repr(float(v)) for v in data.ravel())}]\n"

    path.write_text(f"image_width: {info['size'][0]}\nimage_height: {info['size'][1]}\ncamera_name: {name}\n"
                    + mat("camera_matrix", 3, 3, info["K"]) + "distortion_model: plumb_bob\n"
                    + mat("distortion_coefficients", 1, info["D"].size, info["D"])
                    + mat("rectification_matrix", 3, 3, info["R"]) + mat("projection_matrix", 3, 4, info["P"]))


# ----------------------------------------------------------------------------------------- writing bags


class BagBuilder:
    """Messages for one bag, written as ROS 1 (``ros1``), ROS 2 sqlite3 (``sqlite3``) or MCAP (``mcap``)."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.ros1 = kind == "ros1"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        self.messages: list[tuple[str, str, int, bytes]] = []

    def _header(self, stamp_ns: int) -> Any:
        T, H = self.ts.types["builtin_interfaces/msg/Time"], self.ts.types["std_msgs/msg/Header"]
        t = T(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
        return H(seq=0, stamp=t, frame_id="cam") if self.ros1 else H(stamp=t, frame_id="cam")

    def _add(self, topic: str, msg: Any, bag_time: int, cut: int | None = None) -> None:
        raw = (self.ts.serialize_ros1 if self.ros1 else self.ts.serialize_cdr)(msg, msg.__msgtype__)
        self.messages.append((topic, msg.__msgtype__, bag_time, bytes(raw[:cut] if cut else raw)))

    def image(self, topic: str, stamp_ns: int, rgb: np.ndarray, encoding: str, pad: int = 0, big: bool = False,
              truncate: int = 0, cut: int | None = None) -> None:
        """``rgb`` encoded as ``encoding``; ``pad`` bytes of row padding; ``truncate`` data bytes left out."""
        arr = encode(rgb, encoding, big)
        h, w = arr.shape[:2]
        rows = arr.reshape(h, -1).view(np.uint8)
        if pad:
            rows = np.hstack([rows, np.full((h, pad), 7, np.uint8)])
        data = np.ascontiguousarray(rows).reshape(-1)
        if truncate:
            data = data[:-truncate]
        msg = self.ts.types["sensor_msgs/msg/Image"](
            header=self._header(stamp_ns), height=h, width=w, encoding=encoding, is_bigendian=int(big),
            step=rows.shape[1], data=data)
        self._add(topic, msg, stamp_ns + 1_000_000, cut)

    def compressed(self, topic: str, stamp_ns: int, rgb: np.ndarray, fmt: str = "png") -> None:
        ok, buf = cv2.imencode(f".{fmt}", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        assert ok
        msg = self.ts.types["sensor_msgs/msg/CompressedImage"](
            header=self._header(stamp_ns), format=f"bgr8; {fmt} compressed bgr8", data=buf.reshape(-1))
        self._add(topic, msg, stamp_ns + 1_000_000)

    def camera_info(self, topic: str, stamp_ns: int, info: dict[str, Any]) -> None:
        t = self.ts.types
        roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        mats = dict(zip(names, (info["D"], info["K"].ravel(), info["R"].ravel(), info["P"].ravel()), strict=True))
        msg = t["sensor_msgs/msg/CameraInfo"](
            header=self._header(stamp_ns), height=info["size"][1], width=info["size"][0],
            distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **mats)
        self._add(topic, msg, stamp_ns)

    def write(self, path: Path) -> Path:
        """Write the bag (messages sorted by bag time); returns the path to give process-bag."""
        order = sorted(self.messages, key=lambda m: m[2])
        if self.ros1:
            from rosbags.rosbag1 import Writer

            path = path.with_suffix(".bag")
            with Writer(path) as writer:
                self._write_all(writer, order)
            return path
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if self.kind == "mcap" else StoragePlugin.SQLITE3
        with Writer(path, version=9, storage_plugin=plugin) as writer:
            self._write_all(writer, order)
        return path

    def _write_all(self, writer: Any, order: list[tuple[str, str, int, bytes]]) -> None:
        connections: dict[str, Any] = {}
        for topic, msgtype, _t, _raw in order:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=self.ts)
        for topic, _msgtype, bag_time, raw in order:
            writer.write(connections[topic], bag_time, raw)


def encode(rgb: np.ndarray, encoding: str, big: bool = False) -> np.ndarray:
    """H x W x C pixels of ``rgb`` in a ROS encoding (16-bit: value * 257, so that // 257 gives it back)."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    table = {
        "rgb8": rgb, "bgr8": rgb[:, :, ::-1], "8UC3": rgb[:, :, ::-1], "mono8": grey, "8UC1": grey,
        "rgba8": np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)]),
        "bgra8": np.dstack([rgb[:, :, ::-1], np.full(rgb.shape[:2], 9, np.uint8)]),
        "mono16": grey.astype(np.uint16) * 257, "16UC1": grey.astype(np.uint16) * 257,
        "rgb16": rgb.astype(np.uint16) * 257, "bgr16": rgb[:, :, ::-1].astype(np.uint16) * 257,
    }
    arr = np.ascontiguousarray(table[encoding])
    if arr.dtype == np.uint16:
        arr = arr.astype(">u2" if big else "<u2")
    return arr.reshape(arr.shape[0], arr.shape[1], -1)


def stamp(k: int, jitter_us: int = 0) -> int:
    return T0 * 1_000_000_000 + k * 100_000_000 + jitter_us * 1000


def standard_bag(kind: str, pair: tuple[np.ndarray, np.ndarray], infos: tuple[dict, dict], path: Path) -> Path:
    """Three good frames in different raw encodings, one frame with truncated image data, one unmatched frame,
    one message that does not deserialize; jittered stamps."""
    L, R = pair
    b = BagBuilder(kind)
    b.camera_info(LEFT_INFO, stamp(0, -500), infos[0])
    b.camera_info(RIGHT_INFO, stamp(0, -500), infos[1])
    b.image(LEFT, stamp(0), L, "rgb8")
    b.image(RIGHT, stamp(0, 1500), R, "rgb8")
    b.image(LEFT, stamp(1, 300), L, "bgr8", pad=5)
    b.image(RIGHT, stamp(1, -2000), R, "rgba8")
    b.image(LEFT, stamp(2), L, "bgra8", pad=2)
    b.image(RIGHT, stamp(2, 4000), R, "rgb16", big=True)
    b.image(LEFT, stamp(3), L, "rgb8", truncate=100)  # synchronised, but its image data is short
    b.image(RIGHT, stamp(3, 100), R, "rgb8")
    b.image(LEFT, stamp(4), L, "rgb8")  # unmatched: its right partner is 20 ms away
    b.image(RIGHT, stamp(4, 20000), R, "rgb8")
    b.image(LEFT, stamp(5), L, "rgb8", cut=40)  # does not deserialize
    return b.write(path)


# ----------------------------------------------------------------------------------------- helpers




@pytest.fixture(scope="module")
def reference(tmp_path_factory, pair, rig_infos) -> dict[str, Any]:
    """``stereopipe process`` on the same pair (PNG files) with the same camera_info as ROS YAML files."""
    from stereopipe.cli import main

    d = tmp_path_factory.mktemp("reference")
    cv2.imwrite(str(d / "left.png"), cv2.cvtColor(pair[0], cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(d / "right.png"), cv2.cvtColor(pair[1], cv2.COLOR_RGB2BGR))
    (d / "calib").mkdir()
    _write_yaml(d / "calib" / "left.yaml", "left", rig_infos[0])
    _write_yaml(d / "calib" / "right.yaml", "right", rig_infos[1])
    try:
        main(["process", str(d / "calib"), str(d / "left.png"), str(d / "right.png"), "-o", str(d / "out"), *FLAGS])
    except SystemExit as exc:
        assert exc.code in (0, None), exc
    return {"dir": d, "disparity": read_pfm(d / "out" / "disparity.pfm")}


# ----------------------------------------------------------------------------------------- tests


@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap"])
def test_process_bag_matches_process_on_the_same_pair(kind, tmp_path, capsys, pair, rig_infos, reference):
    bag = standard_bag(kind, pair, rig_infos, tmp_path / "bag")
    out = tmp_path / "out"
    res = run_main(capsys, "process-bag", bag, "--left-topic", LEFT, "--right-topic", RIGHT, "-o", out, *FLAGS)
    assert res.returncode == 3, res.stderr  # the frame with truncated data failed, the others were written
    assert "Traceback" not in res.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["messages"] == {"left": 6, "right": 5}
    assert report["synchronised"] == 4 and report["unmatched"] == {"left": 1, "right": 1}
    assert report["unreadable"] == 1 and report["unreadable_messages"][0]["topic"] == LEFT
    assert report["processed"] == 3 and report["failed"] == 1
    assert report["calibration"] == f"camera_info {LEFT_INFO} + {RIGHT_INFO}"
    names = [f["name"] for f in report["frames"]]
    assert names[0] == f"000000_{T0}.000000000" and names[1] == f"000001_{T0}.100300000"
    failed = report["frames"][3]
    assert failed["status"] == "failed" and "truncated" in failed["error"] and LEFT in failed["error"]
    assert not (out / names[3]).exists()
    assert f"skipped {names[3]}" in res.stderr and "1 unreadable" in res.stdout
    for name in names[:3]:
        np.testing.assert_array_equal(read_pfm(out / name / "disparity.pfm"), reference["disparity"])
    assert report["frames"][0]["stamp_difference_s"] == pytest.approx(0.0015)
    # the sequence overlaps its frames by default; --no-overlap runs them one after another, same outputs
    assert report["overlap"] is True
    seq = tmp_path / "sequential"
    res = run_main(capsys, "process-bag", bag, "--left-topic", LEFT, "--right-topic", RIGHT, "-o", seq, *FLAGS,
                   "--no-overlap")
    assert res.returncode == 3 and json.loads((seq / "report.json").read_text())["overlap"] is False
    for name in names[:3]:
        assert (seq / name / "disparity.pfm").read_bytes() == (out / name / "disparity.pfm").read_bytes()


def test_compressed_topics_and_their_camera_info(tmp_path, capsys, pair, rig_infos, reference):
    """CompressedImage (PNG) topics; their camera_info is found next to the image topic, not the transport."""
    b = BagBuilder("mcap")
    b.camera_info(LEFT_INFO, stamp(0), rig_infos[0])
    b.camera_info(RIGHT_INFO, stamp(0), rig_infos[1])
    for k in range(2):
        b.compressed(LEFT + "/compressed", stamp(k), pair[0])
        b.compressed(RIGHT + "/compressed", stamp(k, 10), pair[1])
    bag = b.write(tmp_path / "compressed")
    out = tmp_path / "out"
    res = run_main(capsys, "process-bag", bag, "--left-topic", LEFT + "/compressed", "--right-topic",
                   RIGHT + "/compressed", "-o", out, *FLAGS)
    assert res.returncode == 0, res.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["processed"] == 2 and report["calibration"] == f"camera_info {LEFT_INFO} + {RIGHT_INFO}"
    for f in report["frames"]:
        np.testing.assert_array_equal(read_pfm(out / f["folder"] / "disparity.pfm"), reference["disparity"])


def test_decoding_every_encoding(pair):
    """Each raw encoding (padding, byte order) and each compressed format decodes to the same RGB pixels."""
    from stereopipe.sources.ros_image import message_to_rgb

    L = pair[0]
    grey = np.repeat(cv2.cvtColor(L, cv2.COLOR_RGB2GRAY)[:, :, None], 3, axis=2)
    b = BagBuilder("sqlite3")
    cases = [("rgb8", False, L), ("bgr8", False, L), ("8UC3", False, L), ("rgba8", False, L), ("bgra8", False, L),
             ("mono8", False, grey), ("8UC1", False, grey), ("mono16", False, grey), ("mono16", True, grey),
             ("16UC1", True, grey), ("rgb16", False, L), ("bgr16", True, L)]
    for encoding, big, expected in cases:
        for pad in (0, 3):
            b.messages.clear()
            b.image(LEFT, stamp(0), L, encoding, pad=pad, big=big)
            msg = b.ts.deserialize_cdr(b.messages[0][3], "sensor_msgs/msg/Image")
            got = message_to_rgb(msg, "sensor_msgs/msg/Image", "test")
            np.testing.assert_array_equal(got, expected, err_msg=f"{encoding} big={big} pad={pad}")
    b.messages.clear()
    b.compressed(LEFT, stamp(0), L, "png")
    b.compressed(LEFT, stamp(0), L, "jpg")
    png, jpg = (b.ts.deserialize_cdr(m[3], "sensor_msgs/msg/CompressedImage") for m in b.messages)
    np.testing.assert_array_equal(message_to_rgb(png, "sensor_msgs/msg/CompressedImage", "t"), L)
    assert np.abs(message_to_rgb(jpg, "sensor_msgs/msg/CompressedImage", "t").astype(int) - L).mean() < 4


def test_bayer_is_demosaiced(pair):
    from stereopipe.sources.ros_image import message_to_rgb

    L = cv2.GaussianBlur(pair[0], (5, 5), 0)
    h, w = L.shape[:2]
    mosaic = np.empty((h, w), np.uint8)  # RGGB: R at (0, 0), B at (1, 1)
    mosaic[0::2, 0::2], mosaic[0::2, 1::2] = L[0::2, 0::2, 0], L[0::2, 1::2, 1]
    mosaic[1::2, 0::2], mosaic[1::2, 1::2] = L[1::2, 0::2, 1], L[1::2, 1::2, 2]

    class Msg:
        height, width, step, encoding, is_bigendian = h, w, w, "bayer_rggb8", 0
        data = mosaic.reshape(-1)

    rgb = message_to_rgb(Msg(), "sensor_msgs/msg/Image", "t")
    assert np.abs(rgb[4:-4, 4:-4].astype(int) - L[4:-4, 4:-4]).mean() < 4  # right channel order


def test_bad_messages_and_topics_are_named(tmp_path, capsys, pair, rig_infos):
    from stereopipe.sources.ros_image import message_to_rgb

    b = BagBuilder("mcap")
    b.image(LEFT, stamp(0), pair[0], "rgb8")
    b.camera_info(LEFT_INFO, stamp(0), rig_infos[0])
    bag = b.write(tmp_path / "one")
    out = tmp_path / "out"
    res = run_main(capsys, "process-bag", bag, "--left-topic", LEFT, "--right-topic", "/nope", "-o", out)
    assert res.returncode == 1 and "no topic '/nope'" in res.stderr and LEFT in res.stderr
    assert "sensor_msgs/msg/Image" in res.stderr and not out.exists()
    res = run_main(capsys, "process-bag", bag, "--left-topic", LEFT, "--right-topic", LEFT_INFO, "-o", out)
    assert res.returncode == 1 and "CameraInfo" in res.stderr and "expected sensor_msgs/msg/Image" in res.stderr
    res = run_main(capsys, "process-bag", tmp_path / "missing.bag", "--left-topic", LEFT, "--right-topic", RIGHT,
                   "-o", out)
    assert res.returncode == 1 and "no such bag" in res.stderr
    res = run_main(capsys, "process-bag", bag, "--right-topic", RIGHT)
    assert res.returncode == 2 and "--left-topic" in res.stderr

    class Msg:
        height, width, step, encoding, is_bigendian = 2, 2, 6, "yuv422", 0
        data = np.zeros(12, np.uint8)

    with pytest.raises(Exception, match="'yuv422' is not supported"):
        message_to_rgb(Msg(), "sensor_msgs/msg/Image", "t")
    Msg.encoding, Msg.step = "rgb8", 5
    with pytest.raises(Exception, match="step 5 is less than"):
        message_to_rgb(Msg(), "sensor_msgs/msg/Image", "t")


def test_sync_window_every_and_no_camera_info(tmp_path, capsys, pair, rig_infos, reference):
    """--calib instead of camera_info, --every, --start/--end, and a bag whose stamps never meet."""
    L, R = pair
    b = BagBuilder("ros1")
    for k in range(6):
        b.image(LEFT, stamp(k), L, "rgb8")
        b.image(RIGHT, stamp(k, -1000 if k % 2 else 2000), R, "bgr8")
    bag = b.write(tmp_path / "run")
    out = tmp_path / "out"
    args = ("process-bag", bag, "--left-topic", LEFT, "--right-topic", RIGHT, "-o", out, *FLAGS)
    res = run_main(capsys, *args)
    assert res.returncode == 1 and "no camera_info topic" in res.stderr and "--calib" in res.stderr
    calib = reference["dir"] / "calib"
    res = run_main(capsys, *args, "--calib", calib, "--every", "2", "--start", "0.05", "--end", "0.45")
    assert res.returncode == 0, res.stderr
    report = json.loads((out / "report.json").read_text())
    # bag times are stamp + 1 ms; the window [0.05, 0.45) s after the first message holds frames 1..4
    assert report["synchronised"] == 4 and report["selected"] == 2 and report["calibration"] == str(calib)
    assert [f["index"] for f in report["frames"]] == [0, 2]
    np.testing.assert_array_equal(read_pfm(out / report["frames"][1]["folder"] / "disparity.pfm"),
                                  reference["disparity"])
    res = run_main(capsys, *args, "--calib", calib, "--sync-tolerance", "0.0005")
    assert res.returncode == 1 and "no synchronised frames" in res.stderr and "0.001000 s apart" in res.stderr


def test_camera_info_of_a_distorted_raw_rig_and_changes(tmp_path, pair):
    """A raw (distorted, unrectified) rig from camera_info messages equals the same YAML files read by
    load_calibration; a camera_info that changes during the bag gives a warning."""
    from calib.io import load_calibration
    from stereopipe.sources.bag import BagFrames, BagSelection

    K1 = np.array([[700.0, 0, 110], [0, 702, 95], [0, 0, 1]])
    K2 = np.array([[698.0, 0, 114], [0, 699, 92], [0, 0, 1]])
    D1, D2 = np.array([-0.2, 0.05, 0.001, -0.001, 0.0]), np.array([-0.18, 0.04, 0.0, 0.001, 0.0])
    R = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))[0]
    T = np.array([-0.12, 0.002, 0.001])
    R1, R2, P1, P2, *_ = cv2.stereoRectify(K1, D1, K2, D2, SIZE, R, T.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY,
                                           alpha=0)
    infos = _info(K1, D1, R1, P1), _info(K2, D2, R2, P2)
    (tmp_path / "yaml").mkdir()
    _write_yaml(tmp_path / "yaml" / "left.yaml", "left", infos[0])
    _write_yaml(tmp_path / "yaml" / "right.yaml", "right", infos[1])
    b = BagBuilder("sqlite3")
    b.camera_info(LEFT_INFO, stamp(0), infos[0])
    b.camera_info(RIGHT_INFO, stamp(0), infos[1])
    b.camera_info(LEFT_INFO, stamp(1), _info(K1 * [[1.01], [1], [1]], D1, R1, P1))
    b.image(LEFT, stamp(0), pair[0], "rgb8")
    b.image(RIGHT, stamp(0), pair[1], "rgb8")
    bag = b.write(tmp_path / "raw")
    with BagFrames(bag, BagSelection(LEFT, RIGHT)) as frames:
        calib = frames.calibration()
        assert len(frames) == 1
    expected = load_calibration(tmp_path / "yaml")
    for name in ("K1", "D1", "K2", "D2", "R", "T", "R1", "R2", "P1", "P2", "Q"):
        np.testing.assert_allclose(getattr(calib, name), getattr(expected, name), atol=1e-12, err_msg=name)
    np.testing.assert_allclose(calib.R, R, atol=1e-9)
    np.testing.assert_allclose(calib.T, T, atol=1e-9)
    assert not calib.is_rectified and calib.image_size == SIZE
    assert any("camera_info changed 1 time" in w for w in frames.warnings)


def test_rectified_camera_info_gives_the_rectified_rig(rig_infos):
    from calib.errors import CalibrationError
    from calib.formats.ros import rig_from_camera_infos

    def mapping(info: dict) -> dict:
        return {"image_width": SIZE[0], "image_height": SIZE[1], "camera_matrix": {"data": info["K"].ravel()},
                "distortion_coefficients": {"data": info["D"]}, "rectification_matrix": {"data": info["R"].ravel()},
                "projection_matrix": {"data": info["P"].ravel()}}

    calib = rig_from_camera_infos(mapping(rig_infos[0]), mapping(rig_infos[1]), "l", "r")
    assert calib.is_rectified and calib.baseline == pytest.approx(0.08)
    P = rig_infos[1]["P"].copy()
    P[0, 3] *= -1  # the right camera to the left of the reference
    swapped = dict(mapping(rig_infos[1]), projection_matrix={"data": P.ravel()})
    with pytest.raises(CalibrationError, match="swapped"):
        rig_from_camera_infos(mapping(rig_infos[0]), swapped, "l", "r")


def test_match_stamps_nearest_within_tolerance():
    from stereopipe.sources.bag import match_stamps

    left = np.array([0, 100, 200, 300, 400])
    right = np.array([103, 1, 196, 350, 205])
    assert match_stamps(left, right, 5) == [(0, 1), (1, 0), (2, 2)]  # 196 is 4 away, 205 is 5: the nearest
    assert match_stamps(left, right, 2) == [(0, 1)]
    assert match_stamps(np.array([200, 208]), np.array([205]), 5) == [(1, 0)]  # each right used once: closest
    assert match_stamps(np.array([], np.int64), right, 5) == []


def test_help_does_not_import_rosbags():
    import sys

    code = ("import sys; from stereopipe.cli import main\ntry:\n    main(['process-bag', '--help'])\n"
            "except SystemExit:\n    pass\nassert 'rosbags' not in sys.modules, 'rosbags imported'\n"
            "assert 'torch' not in sys.modules, 'torch imported'")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
