"""``stereopipe process-bag --sbs VIDEO`` and ``--left-video A --right-video B``: videos the tests write with
OpenCV's VideoWriter (lossless FFV1 where the build has it), processed like the same pair of image files."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_main

from cfpnet.data.disparity_io import read_pfm
from tests.conftest import EXAMPLE

SIZE = (224, 186)  # even: some codecs round odd frame sizes down
FLAGS = ("--method", "sgm", "--max-disparity", "48", "--rescale-calibration")
CALIB = EXAMPLE / "calib.txt"


@pytest.fixture(scope="module")
def pair() -> tuple[np.ndarray, np.ndarray]:
    """The bundled pair, downscaled, as BGR (what VideoWriter takes)."""
    return tuple(cv2.resize(cv2.imread(str(EXAMPLE / n)), SIZE, interpolation=cv2.INTER_AREA)  # type: ignore[return-value]
                 for n in ("im0.png", "im1.png"))


def write_video(path: Path, frames: list[np.ndarray], fps: float = 10.0) -> bool:
    """Write ``frames`` (BGR); True when the codec is lossless (FFV1), False for the MJPG fallback."""
    h, w = frames[0].shape[:2]
    for fourcc, lossless in (("FFV1", True), ("MJPG", False)):
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
        if writer.isOpened():
            for f in frames:
                writer.write(f)
            writer.release()
            return lossless
        writer.release()
    pytest.skip("OpenCV's build writes neither FFV1 nor MJPG video")




@pytest.fixture(scope="module")
def reference(tmp_path_factory, pair) -> np.ndarray:
    """Disparity of ``stereopipe process`` on the same pair as PNG files."""
    from stereopipe.cli import main

    d = tmp_path_factory.mktemp("reference")
    cv2.imwrite(str(d / "left.png"), pair[0])
    cv2.imwrite(str(d / "right.png"), pair[1])
    try:
        main(["process", str(CALIB), str(d / "left.png"), str(d / "right.png"), "-o", str(d / "out"), *FLAGS])
    except SystemExit as exc:
        assert exc.code in (0, None), exc
    return read_pfm(d / "out" / "disparity.pfm")


def _assert_matches(disparity: np.ndarray, reference: np.ndarray, lossless: bool) -> None:
    if lossless:
        np.testing.assert_array_equal(disparity, reference)
        return
    both = np.isfinite(disparity) & np.isfinite(reference)
    assert both.mean() > 0.5 and np.median(np.abs(disparity[both] - reference[both])) < 0.5


def test_side_by_side_video(tmp_path, capsys, pair, reference):
    video = tmp_path / "sbs.avi"
    lossless = write_video(video, [np.hstack(pair)] * 3)
    out = tmp_path / "out"
    res = run_main(capsys, "process-bag", "--sbs", video, "--calib", CALIB, "-o", out, *FLAGS)
    assert res.returncode == 0, res.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["processed"] == 3 and report["layout"] == "lr" and report["frames_selected"] == 3
    assert [f["folder"] for f in report["frames"]] == ["000000", "000001", "000002"]
    assert report["frames"][1]["time_s"] == pytest.approx(0.1)
    for f in report["frames"]:
        _assert_matches(read_pfm(out / f["folder"] / "disparity.pfm"), reference, lossless)
    assert "3/3 frames processed" in res.stdout


def test_pair_of_videos_every_start_and_unequal_lengths(tmp_path, capsys, pair, reference):
    left, right = tmp_path / "left.avi", tmp_path / "right.avi"
    lossless = write_video(left, [pair[0]] * 5)
    write_video(right, [pair[1]] * 4)
    out = tmp_path / "out"
    res = run_main(capsys, "process-bag", "--left-video", left, "--right-video", right, "--calib", CALIB,
                   "-o", out, "--start", "0.1", "--every", "2", *FLAGS)
    assert res.returncode == 0, res.stderr
    report = json.loads((out / "report.json").read_text())
    assert [f["frame_index"] for f in report["frames"]] == [1, 3]
    assert report["frames_declared"] == [5, 4]
    assert any("ended after 4 frames" in w for w in report["warnings"]) and "ended after 4 frames" in res.stderr
    _assert_matches(read_pfm(out / "000003" / "disparity.pfm"), reference, lossless)


def test_layouts_split_the_frame(tmp_path):
    from stereopipe.sources.video import VideoFrames

    a = np.zeros((32, 48, 3), np.uint8)
    a[:, :, 2] = 200  # red in BGR
    b = np.zeros_like(a)
    b[:, :, 0] = 200  # blue
    lr, tb = tmp_path / "lr.avi", tmp_path / "tb.avi"
    write_video(lr, [np.hstack([a, b])] * 2)
    write_video(tb, [np.vstack([a, b])] * 2)
    for path, layout, first in ((lr, "lr", 0), (lr, "rl", 2), (tb, "tb", 0)):
        with VideoFrames(sbs=path, layout=layout) as frames:
            assert frames.image_size() == (48, 32)
            sources = list(frames)
            assert len(sources) == 2
            left, right = sources[0].read()
            assert left.shape == right.shape == (32, 48, 3)
            assert left[..., first].mean() > 150 and right[..., 2 - first].mean() > 150  # RGB: red, blue


def test_video_errors(tmp_path, capsys):
    not_video = tmp_path / "x.avi"
    not_video.write_bytes(b"not a video at all")
    out = tmp_path / "out"
    res = run_main(capsys, "process-bag", "--sbs", not_video, "-o", out)
    assert res.returncode == 2 and "--calib" in res.stderr
    res = run_main(capsys, "process-bag", "--sbs", not_video, "--calib", CALIB, "-o", out)
    assert res.returncode == 1 and "cannot open the video" in res.stderr and not out.exists()
    res = run_main(capsys, "process-bag", "--left-video", not_video, "--calib", CALIB, "-o", out)
    assert res.returncode == 2 and "--right-video" in res.stderr
    odd = tmp_path / "odd.avi"
    write_video(odd, [np.zeros((20, 31, 3), np.uint8)])
    res = run_main(capsys, "process-bag", "--sbs", odd, "--calib", CALIB, "-o", out)
    assert res.returncode == 1 and "odd" in res.stderr
