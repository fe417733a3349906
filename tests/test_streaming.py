"""Overlapped sequences (stereopipe.streaming): the same outputs as one frame after another, frames in order,
a failing frame isolated, threads stopped when the run ends, signals still clean."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_main

from stereopipe.streaming import FrameStream, ordered_map
from tests.conftest import EXAMPLE, REPO

# -- FrameStream ------------------------------------------------------------------------------------------


def _slow(factor: float):
    def step(x: int) -> int:
        time.sleep(factor * ((x * 7) % 5))  # uneven step times: order must come from the stream
        return x

    return step


def _fail_on(bad: int):
    def step(x: int) -> int:
        if x == bad:
            raise ValueError(f"item {x} is bad")
        return x * 10

    return step


@pytest.mark.parametrize("overlap", [True, False])
def test_stream_keeps_order_and_isolates_a_failing_item(overlap):
    steps = [("slow", _slow(0.002)), ("fail", _fail_on(3)), ("inc", lambda x: x + 1)]
    with FrameStream(range(8), steps, overlap=overlap) as jobs:
        got = [(job.item, job.value, job.step, type(job.error).__name__ if job.error else None) for job in jobs]
    assert [g[0] for g in got] == list(range(8))
    assert got[3] == (3, 3, "fail", "ValueError")  # the later step was skipped, the value is the last good one
    assert [g[1] for g in got if g[0] != 3] == [x * 10 + 1 for x in range(8) if x != 3]


def test_stream_raises_an_error_of_the_items_after_the_good_ones():
    def items():
        yield from range(3)
        raise OSError("the bag is truncated")

    seen = []
    with pytest.raises(OSError, match="truncated"), FrameStream(items(), [("id", lambda x: x)]) as jobs:
        for job in jobs:
            seen.append(job.value)
    assert seen == [0, 1, 2]


def test_stream_threads_end_with_the_block():
    before = set(threading.enumerate())
    with pytest.raises(KeyboardInterrupt), FrameStream(range(100), [("a", _slow(0.01)), ("b", _slow(0.01))]) as jobs:
        for job in jobs:
            if job.item == 2:
                raise KeyboardInterrupt  # what Ctrl-C raises in the consumer
    assert set(threading.enumerate()) == before


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_ordered_map_keeps_input_order_with_a_bounded_number_in_flight(workers):
    lock, running, most = threading.Lock(), [0], [0]

    def fn(x: int) -> int:
        with lock:
            running[0] += 1
            most[0] = max(most[0], running[0])
        time.sleep(0.002 * ((x * 7) % 5))  # uneven: a later item often finishes first
        with lock:
            running[0] -= 1
        return x * x

    assert list(ordered_map(fn, range(20), workers=workers)) == [x * x for x in range(20)]
    assert most[0] <= workers
    if workers > 1:
        assert most[0] == workers  # the calls did overlap


def test_ordered_map_raises_at_the_failing_items_turn_and_leaves_no_thread():
    before = set(threading.enumerate())

    def fn(x: int) -> int:
        if x == 3:
            raise ValueError("item 3")
        time.sleep(0.01)
        return x

    seen = []
    with pytest.raises(ValueError, match="item 3"):
        for value in ordered_map(fn, range(10), workers=2):
            seen.append(value)
    assert seen == [0, 1, 2]
    assert set(threading.enumerate()) == before


# -- process, overlapped against sequential -----------------------------------------------------------------


def _sequence(folder: Path, n: int, broken: int | None = None) -> tuple[Path, Path]:
    """``n`` shifted copies of the bundled pair (distinct frames), frame ``broken`` unreadable."""
    left, right = (cv2.imread(str(EXAMPLE / name)) for name in ("im0.png", "im1.png"))
    for side in ("L", "R"):
        (folder / side).mkdir(parents=True)
    for i in range(n):
        for side, img in (("L", left), ("R", right)):
            path = folder / side / f"f{i}.png"
            if i == broken:
                path.write_bytes(b"not a png")
            else:
                cv2.imwrite(str(path), np.roll(img, 3 * i, axis=1))
    return folder / "L", folder / "R"


def _strip(data: object) -> object:
    if isinstance(data, dict):
        return {k: _strip(v) for k, v in data.items()
                if k not in ("timings_s", "timings", "time_s", "total_s", "frames_per_second", "memory_limit_bytes",
                             "overlap")}
    if isinstance(data, list):
        return [_strip(v) for v in data]
    return data


def _normalised(path: Path) -> bytes | object:
    if path.name == "report.json":
        return _strip(json.loads(path.read_text()))
    if path.suffix == ".html":  # the per-stage time figure and "N.NN s" texts differ from run to run
        text = re.sub(r'Plotly\.newPlot\("fig-timings".*?</script>', "", path.read_text(), flags=re.S)
        return re.sub(r"\d+(?:\.\d+)? s\b", "", text)
    return path.read_bytes()


def _outputs(out: Path) -> dict[str, object]:
    """Every file of the committed run (what OUT's links point into), normalised."""
    from stereopipe.output_dir import committed_run

    run = committed_run(out)
    assert run is not None
    return {str(p.relative_to(run)): _normalised(p) for p in sorted(run.rglob("*")) if p.is_file()}


def test_overlapped_outputs_equal_sequential_ones_with_a_failing_frame(tmp_path, capsys):
    left, right = _sequence(tmp_path / "seq", 5, broken=2)
    runs = {}
    for flag in ("--overlap", "--no-overlap"):
        out = tmp_path / flag.strip("-")
        res = run_main(capsys, "process", EXAMPLE / "calib.txt", left, right, "-o", out, "--method", "sgm", flag)
        assert res.returncode == 3, res.stderr  # some frames failed, the others were written
        assert "skipped f2" in res.stderr and "frames/s" in res.stdout
        summary = json.loads((out / "report.json").read_text())
        assert summary["overlap"] is (flag == "--overlap") and summary["frames_per_second"] > 0
        assert [f["name"] for f in summary["frames"]] == [f"f{i}" for i in range(5)]
        assert [f["status"] for f in summary["frames"]] == ["ok", "ok", "failed", "ok", "ok"]
        assert "f2.png" in summary["frames"][2]["error"] and not (out / "f2").exists()
        runs[flag] = _outputs(out)
    assert runs["--overlap"] == runs["--no-overlap"]
    assert "f4/disparity.pfm" in runs["--overlap"]
    # frames stay in order: each folder holds its own frame (frames differ by a shift)
    pfm = {i: runs["--overlap"][f"f{i}/disparity.pfm"] for i in (0, 1, 3, 4)}
    assert len(set(pfm.values())) == 4


def test_overlap_is_a_config_key(tmp_path):
    from stereopipe.config import ConfigError, ProcessConfig

    assert ProcessConfig().overlap is True
    assert ProcessConfig.from_dict({"stages": ["rectify"], "overlap": False}).overlap is False
    with pytest.raises(ConfigError, match="overlap"):
        ProcessConfig.from_dict({"stages": ["rectify"], "overlap": "yes"})


@pytest.mark.slow
def test_sigterm_mid_sequence_leaves_no_outputs(tmp_path):
    from stereopipe.output_dir import META

    left, right = _sequence(tmp_path / "seq", 40)
    out = tmp_path / "out"
    for sig, code in ((signal.SIGTERM, 143), (signal.SIGINT, 130)):
        proc = subprocess.Popen([sys.executable, "-m", "stereopipe", "process", str(EXAMPLE / "calib.txt"), str(left),
                                 str(right), "-o", str(out), "--method", "sgm"], cwd=REPO, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        runs, deadline = out / META / "runs", time.monotonic() + 120
        # wait until frames are being written (the run's staging folder holds a frame folder)
        while proc.poll() is None and time.monotonic() < deadline and not (
                runs.is_dir() and any(p.is_dir() for r in runs.iterdir() for p in r.iterdir())):
            time.sleep(0.02)
        assert proc.poll() is None, "the run ended before it could be signalled"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == code, (sig, proc.returncode, err)
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        assert not out.exists() or not any(p.name != META for p in out.iterdir())  # nothing became visible
