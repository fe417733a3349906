"""The rectify stage: pass-through of rectified inputs, map caching, backends, and bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from conftest import data_path
from test_rectify_bouguet import rigs

from calib.errors import CalibrationError
from calib.io import load_calibration
from calib.model import StereoCalibration
from stereopipe.errors import ConfigError, InputError
from stereopipe.frame import StereoFrame
from stereopipe.images import read_image
from stereopipe.rectify import Rectifier, RectifyStage

SIZE = (200, 160)


@pytest.fixture(autouse=True)
def private_maps_cache(tmp_path, monkeypatch):
    """Each test starts with an empty on-disk maps cache of its own (computations are counted)."""
    monkeypatch.delenv("STEREOPIPE_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return tmp_path / "cache" / "stereopipe" / "maps"


def calibration(i: int = 0, seed: int = 21) -> StereoCalibration:
    r = rigs(seed, 6, SIZE)[i]
    return StereoCalibration(
        K1=r["K1"],
        D1=r["D1"],
        K2=r["K2"],
        D2=r["D2"],
        R=r["R"],
        T=r["T"],
        image_size=SIZE,
        source="random rig",
    )


def pair(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur((rng.random((SIZE[1], SIZE[0], 3)) * 255).astype(np.uint8), (5, 5), 1.5)
    return img, np.ascontiguousarray(img[:, ::-1])


def test_middlebury_passes_through_without_resampling() -> None:
    scene = data_path("middlebury2014_q", "Adirondack")
    calib = load_calibration(scene / "calib.txt")
    assert calib.is_rectified
    frame = StereoFrame(
        read_image(scene / "im0.png"), read_image(scene / "im1.png"), calib, name="Adirondack"
    )
    left_before = frame.left.copy()
    stage = RectifyStage()
    out = stage(frame)
    assert out.rectified_left is frame.left and out.rectified_right is frame.right  # no copy, no resampling
    np.testing.assert_array_equal(out.rectified_left, left_before)
    g = out.geometry
    assert g.passthrough and not g.vertical
    assert g.focal == pytest.approx(calib.K1[0, 0])
    assert g.doffs == pytest.approx(calib.K2[0, 2] - calib.K1[0, 2])
    assert g.baseline == pytest.approx(calib.baseline)
    assert stage.rectifier.map_computations == 0
    assert out.info["rectify"]["passthrough"] and out.rectify_valid is None
    assert "rectify" in out.timings


def test_maps_computed_once_for_a_sequence() -> None:
    calib = calibration(0)
    stage = RectifyStage()
    outputs = []
    for k in range(5):
        left, right = pair(k)
        frame = stage(
            StereoFrame(left, right, calibration(0), name=f"{k:03d}")
        )  # equal, not identical, calib
        outputs.append(frame)
        assert frame.info["rectify"]["maps_reused"] == (k > 0)
    assert stage.rectifier.map_computations == 1
    assert all(
        f.rectified_left.shape == (SIZE[1], SIZE[0], 3) and f.rectified_left.dtype == np.uint8
        for f in outputs
    )
    # a different calibration gets its own maps; going back to the first one reuses the cache
    stage(StereoFrame(*pair(9), calibration(1)))
    stage(StereoFrame(*pair(10), calib))
    assert stage.rectifier.map_computations == 2


def test_rectified_output_matches_opencv_chain() -> None:
    calib = calibration(2)  # horizontal rig, 5 coefficients
    left, right = pair(3)
    frame = RectifyStage(alpha=0.0)(StereoFrame(left, right, calib))
    R1, R2, P1, P2, *_ = cv2.stereoRectify(
        calib.K1, calib.D1, calib.K2, calib.D2, SIZE, calib.R, calib.T.reshape(3, 1), alpha=0.0
    )
    np.testing.assert_allclose(frame.geometry.P2, P2, rtol=1e-9, atol=1e-9)
    for img, K, D, Rr, P, out in (
        (left, calib.K1, calib.D1, R1, P1, frame.rectified_left),
        (right, calib.K2, calib.D2, R2, P2, frame.rectified_right),
    ):
        mx, my = cv2.initUndistortRectifyMap(K, D, Rr, P, SIZE, cv2.CV_32FC1)
        ref = cv2.remap(img, mx, my, cv2.INTER_LINEAR)
        assert np.abs(out.astype(int) - ref.astype(int)).max() <= 1
    valid_left, valid_right = frame.rectify_valid
    assert (
        valid_left.shape == (SIZE[1], SIZE[0]) and valid_left.mean() > 0.95
    )  # alpha = 0: (almost) all valid


def test_kornia_backend_agrees_with_cv2_and_takes_tensors() -> None:
    calib = calibration(3)  # vertical rig
    left, right = pair(4)
    a = RectifyStage(backend="cv2")(StereoFrame(left, right, calib))
    b = RectifyStage(backend="kornia")(StereoFrame(left, right, calib))
    assert a.geometry.vertical and b.info["rectify"]["backend"] == "kornia"
    for x, y in ((a.rectified_left, b.rectified_left), (a.rectified_right, b.rectified_right)):
        assert x.dtype == y.dtype == np.uint8
        assert np.abs(x.astype(int) - y.astype(int)).mean() < 0.05
    # tensors in, tensors out (B x C x H x W, on the tensor's device)
    rect = Rectifier()
    tl = torch.from_numpy(left).permute(2, 0, 1)[None].float()
    tr = torch.from_numpy(right).permute(2, 0, 1)[None].float()
    ol, orr, geometry = rect.rectify(tl, tr, calib)
    assert ol.shape == tl.shape and ol.dtype == torch.float32 and ol.device == tl.device
    ref = torch.from_numpy(a.rectified_left).permute(2, 0, 1)[None].float()
    assert (ol - ref).abs().mean() < 0.5
    assert geometry.vertical


def test_size_mismatch_says_so_and_offers_scaled() -> None:
    calib = calibration(0)
    small = np.zeros((80, 100, 3), np.uint8)
    with pytest.raises(InputError, match=r"100x80.*200x160.*scaled\(\(100, 80\)\)"):
        RectifyStage()(StereoFrame(small, small, calib, name="f0"))
    # the suggested fix works
    frame = RectifyStage()(StereoFrame(small, small, calib.scaled((100, 80))))
    assert frame.rectified_left.shape == (80, 100, 3)
    with pytest.raises(InputError, match="differ in size"):
        RectifyStage()(StereoFrame(np.zeros((160, 200, 3), np.uint8), small, calib))


def test_bad_options_raise_config_errors() -> None:
    with pytest.raises(ConfigError, match="alpha"):
        RectifyStage(alpha=2.0)
    with pytest.raises(ConfigError, match="interpolation"):
        RectifyStage(interpolation="lanczos9")
    with pytest.raises(ConfigError, match="backend"):
        RectifyStage(backend="gpu")


def test_no_calibration_passes_through_with_warning() -> None:
    left, right = pair(5)
    frame = RectifyStage()(StereoFrame(left, right, None))
    assert frame.rectified_left is left and frame.geometry is None
    assert frame.warnings and "no calibration" in frame.warnings[0]


def test_kitti_style_rectified_rig_passes_through() -> None:
    # KITTI's rectified P_rect_02 / P_rect_03: same K, baseline along x only, no distortion.
    left_path = data_path("kitti2015", "training", "image_2", "000046_10.png")
    right_path = data_path("kitti2015", "training", "image_3", "000046_10.png")
    left, right = read_image(left_path), read_image(right_path)
    h, w = left.shape[:2]
    K = np.array([[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]])
    calib = StereoCalibration(K1=K, D1=[], K2=K, D2=[], R=np.eye(3), T=[-0.5327, 0, 0], image_size=(w, h))
    frame = RectifyStage(alpha=1.0)(StereoFrame(left, right, calib))
    assert frame.rectified_left is left and frame.rectified_right is right
    assert frame.geometry.passthrough and frame.geometry.doffs == 0
    assert frame.geometry.baseline == pytest.approx(0.5327)


def test_degenerate_rectification_and_bad_device_are_reported() -> None:
    # A very wide camera whose distortion model folds over inside the image: OpenCV itself returns a
    # negative focal length at alpha = 1 for this rig; the stage refuses it with a clear error.
    r = rigs(12, 12, SIZE)[4]
    calib = StereoCalibration(
        K1=r["K1"], D1=r["D1"], K2=r["K2"], D2=r["D2"], R=r["R"], T=r["T"], image_size=SIZE, source="rig.yaml"
    )
    P1 = cv2.stereoRectify(r["K1"], r["D1"], r["K2"], r["D2"], SIZE, r["R"], r["T"].reshape(3, 1), alpha=1.0)[
        2
    ]
    assert P1[0, 0] < 0
    with pytest.raises(CalibrationError, match=r"rig.yaml.*degenerate.*alpha=0"):
        RectifyStage(alpha=1.0)(StereoFrame(*pair(0), calib))
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="device"):
            RectifyStage(device="cuda")


# ------------------------------------------------------------------------------ on-disk maps cache
# torch's maps (the Kornia path) are stored on disk; OpenCV's are built faster than they load.


def _rectified(stage: RectifyStage, k: int = 0):
    left, right = pair(k)
    return stage(StereoFrame(left, right, calibration(0)))


def test_a_second_run_loads_the_maps_from_disk_and_rectifies_bit_identically(private_maps_cache) -> None:
    first = RectifyStage(backend="kornia")  # a run: computes the maps and stores them
    a = _rectified(first)
    assert first.rectifier.map_computations == 1 and a.info["rectify"]["maps"] == "computed"
    assert len(list(private_maps_cache.glob("*.npz"))) == 1
    second = RectifyStage(backend="kornia")  # the next run (a new process builds a new stage): loads them
    b = _rectified(second)
    assert second.rectifier.map_computations == 0 and second.rectifier.map_loads == 1
    assert b.info["rectify"]["maps"] == "disk" and not b.info["rectify"]["maps_reused"]
    np.testing.assert_array_equal(a.rectified_left, b.rectified_left)
    np.testing.assert_array_equal(a.rectified_right, b.rectified_right)
    np.testing.assert_array_equal(a.rectify_valid[0], b.rectify_valid[0])
    assert _rectified(second, 1).info["rectify"]["maps"] == "memory"
    # another alpha or calibration is another entry; OpenCV's maps are not stored
    RectifyStage(alpha=1.0, backend="kornia")(StereoFrame(*pair(0), calibration(0)))
    RectifyStage(backend="kornia")(StereoFrame(*pair(0), calibration(1)))
    assert len(list(private_maps_cache.glob("*.npz"))) == 3
    cpu = RectifyStage()
    assert _rectified(cpu).info["rectify"]["maps"] == "computed" and cpu.rectifier.builder == "cv2"
    assert len(list(private_maps_cache.glob("*.npz"))) == 3


def test_corrupted_cache_entries_are_ignored_and_rebuilt(private_maps_cache) -> None:
    reference = _rectified(RectifyStage(backend="kornia"))
    (entry,) = private_maps_cache.glob("*.npz")
    for damage in (b"", b"not an npz file", entry.read_bytes()[: entry.stat().st_size // 2]):
        entry.write_bytes(damage)
        stage = RectifyStage(backend="kornia")
        frame = _rectified(stage)
        assert stage.rectifier.map_computations == 1 and frame.info["rectify"]["maps"] == "computed"
        np.testing.assert_array_equal(frame.rectified_left, reference.rectified_left)
    # an entry holding maps of the wrong shape (e.g. written for another size under this name)
    np.savez(entry, key=np.array(entry.stem), maps=np.zeros((2, 3, 4, 2), np.float32))
    stage = RectifyStage(backend="kornia")
    _rectified(stage)
    assert stage.rectifier.map_computations == 1
    assert _rectified(RectifyStage(backend="kornia")).info["rectify"]["maps"] == "disk"  # rewritten: loads


def test_cache_location_and_switch(tmp_path, monkeypatch) -> None:
    from stereopipe.rectify.cache import cache_dir

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "stereopipe" / "maps"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == tmp_path / "home" / ".cache" / "stereopipe" / "maps"
    monkeypatch.setenv("STEREOPIPE_CACHE", "off")
    assert cache_dir() is None
    stage = RectifyStage(backend="kornia")
    _rectified(stage)
    _rectified(RectifyStage(backend="kornia"))
    assert not (tmp_path / "home" / ".cache").exists()  # nothing written with the cache off
    monkeypatch.setenv("STEREOPIPE_CACHE", str(tmp_path / "mine"))
    _rectified(RectifyStage(backend="kornia"))
    assert len(list((tmp_path / "mine" / "maps").glob("*.npz"))) == 1
    stage = RectifyStage(backend="kornia", cache=False)
    _rectified(stage)
    assert stage.rectifier.map_computations == 1  # cache=False: computed although an entry exists
