"""Hostile inputs and faults against ``stereopipe process``: one line, a documented exit status, and the
output folder holding the previous run's outputs or the new run's, never a mix."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from stereopipe.output_dir import META, OutputTransaction

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "teddy"
CALIB, LEFT, RIGHT = EXAMPLE / "calib.txt", EXAMPLE / "im0.png", EXAMPLE / "im1.png"


def cli(*args: object, timeout: float = 300) -> subprocess.CompletedProcess:
    """The console script's code path in a fresh process."""
    return subprocess.run([sys.executable, "-m", "stereopipe", *map(os.fsdecode, map(_fs, args))],
                          capture_output=True, text=True, errors="backslashreplace", timeout=timeout,
                          cwd=REPO)


def _fs(a: object) -> str | bytes:
    return a if isinstance(a, (str, bytes)) else str(a)


def one_line_error(res: subprocess.CompletedProcess, *needles: str, code: int = 1) -> str:
    assert res.returncode == code, (res.returncode, res.stderr[-2000:])
    assert "Traceback" not in res.stderr, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("stereopipe: error")]
    assert len(lines) == 1, res.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def outputs(out: Path) -> set[str]:
    return {p.name for p in out.iterdir() if p.name != META and p.exists()} if out.exists() else set()


def test_output_path_that_is_a_file_is_refused_before_any_work(tmp_path: Path) -> None:
    f = tmp_path / "out.txt"
    f.write_text("keep me")
    t0 = time.perf_counter()
    res = cli("process", CALIB, LEFT, RIGHT, "-o", f, "--method", "sgm")
    one_line_error(res, str(f), "not a folder")
    assert f.read_text() == "keep me"
    assert time.perf_counter() - t0 < 60  # (not a timing test: the pipeline would take about as long)


def test_fifo_as_input_is_refused_not_read_forever(tmp_path: Path) -> None:
    fifo = tmp_path / "left.png"
    os.mkfifo(fifo)
    one_line_error(cli("process", CALIB, fifo, RIGHT, "-o", tmp_path / "out", "--method", "sgm", timeout=120),
                   "FIFO")
    assert not (tmp_path / "out").exists()


def test_names_that_are_not_utf8(tmp_path: Path) -> None:
    root = os.fsencode(tmp_path)
    left, right, calib = root + b"/l\xff.png", root + b"/r\xfe.png", root + b"/c\xfd.txt"
    for src, dst in ((LEFT, left), (RIGHT, right), (CALIB, calib)):
        with open(dst, "wb") as f:
            f.write(src.read_bytes())
    out = root + b"/o\xfc"
    res = cli("process", calib, left, right, "-o", out, "--method", "sgm")
    assert res.returncode == 0, res.stderr
    assert os.path.isfile(out + b"/disparity.pfm")
    # OpenCV FileStorage calibration under such a name too
    chess = REPO.parent / "shared" / "data" / "calibration" / "opencv_chessboard_9x6"
    if chess.is_dir():
        intr = root + b"/intr\xff.yml"
        with open(intr, "wb") as f:
            f.write((chess / "intrinsics.yml").read_bytes())
        res = cli("info", intr, "--image-size", "640x480")
        assert "Traceback" not in res.stderr and "Segmentation" not in res.stderr


def test_header_bomb_is_refused_fast_and_the_limit_can_be_raised(tmp_path: Path) -> None:
    from test_image_file import _png_declaring

    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(_png_declaring(30000, 30000))
    one_line_error(cli("process", CALIB, bomb, RIGHT, "-o", tmp_path / "o", "--method", "sgm"),
                   "30000x30000", "--max-pixels")
    small = tmp_path / "l.png"
    cv2.imwrite(str(small), cv2.imread(str(LEFT))[:100, :100])
    one_line_error(cli("process", CALIB, small, RIGHT, "-o", tmp_path / "o", "--max-pixels", "5000"),
                   "more than the limit of 5000")


def _sequence(tmp_path: Path, n: int = 3) -> tuple[Path, Path]:
    small_l = cv2.resize(cv2.imread(str(LEFT)), None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    small_r = cv2.resize(cv2.imread(str(RIGHT)), None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    for side, img in (("L", small_l), ("R", small_r)):
        (tmp_path / side).mkdir()
        for i in range(n):
            cv2.imwrite(str(tmp_path / side / f"{i:02d}.png"), img)
    return tmp_path / "L", tmp_path / "R"


def test_sequence_corrupt_first_frame_and_mixed_sizes_are_skipped(tmp_path: Path) -> None:
    left, right = _sequence(tmp_path, 4)
    (left / "00.png").write_bytes(b"\x89PNG corrupt")
    cv2.imwrite(str(right / "02.png"), np.zeros((50, 60, 3), np.uint8))  # other size than its left
    out = tmp_path / "out"
    res = cli("process", CALIB, left, right, "-o", out, "--method", "sgm", "--rescale-calibration")
    assert res.returncode == 3, res.stderr  # some frames failed, the others written
    assert "Traceback" not in res.stderr
    import json

    report = json.loads((out / "report.json").read_text())
    status = {f["name"]: f["status"] for f in report["frames"]}
    assert status == {"00": "failed", "01": "ok", "02": "failed", "03": "ok"}
    assert outputs(out) == {"01", "03", "report.json", "index.html", "plotly.min.js"}
    assert (out / "01" / "disparity.pfm").is_file()
    # every frame failing: an error, nothing written
    for f in left.iterdir():
        f.write_bytes(b"junk")
    res = cli("process", CALIB, left, right, "-o", tmp_path / "none", "--method", "sgm")
    one_line_error(res, "every frame")
    assert not (tmp_path / "none").exists()


def test_colliding_frame_names_get_their_own_folders(tmp_path: Path) -> None:
    from stereopipe.run import frame_folders

    pairs = [(Path("a/x.png"), Path("r1")), (Path("b/x.png"), Path("r2")), (Path("report.png"), Path("r3")),
             (Path("c/report.json.png"), Path("r4")), (Path(".hidden.png"), Path("r5"))]
    names = frame_folders(pairs)
    assert len(set(names)) == len(names)
    assert names[:2] == ["x", "x_2"] and "report.json" not in names and not names[4].startswith(".")


def test_rerun_with_fewer_outputs_and_a_second_writer(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert cli("process", CALIB, LEFT, RIGHT, "-o", out, "--method", "sgm", "--mesh").returncode == 0
    assert "mesh.ply" in outputs(out)
    assert cli("process", CALIB, LEFT, RIGHT, "-o", out, "--method", "sgm").returncode == 0
    assert "mesh.ply" not in outputs(out) and "cloud.ply" in outputs(out)
    holder = OutputTransaction(out)  # another writer holds the folder's lock
    holder.acquire()
    try:
        one_line_error(cli("process", CALIB, LEFT, RIGHT, "-o", out, "--method", "sgm"),
                       "another stereopipe process")
    finally:
        holder.release()
    assert "cloud.ply" in outputs(out)


def test_sigterm_and_sigint_mid_run_keep_the_previous_outputs(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert cli("process", CALIB, LEFT, RIGHT, "-o", out, "--method", "sgm").returncode == 0
    before = {p: (out / p).read_bytes() for p in outputs(out)}
    for sig, code in ((signal.SIGTERM, 143), (signal.SIGINT, 130)):
        proc = subprocess.Popen([sys.executable, "-m", "stereopipe", "process", str(CALIB), str(LEFT), str(RIGHT),
                                 "-o", str(out), "--method", "cfpnet", "--mesh"], cwd=REPO,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                # a test run in the background inherits SIGINT ignored; a terminal's is not
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        # wait until the run has taken the folder (its staging folder exists: main() and its handlers are
        # in place), then signal it inside the pipeline's start-up (torch, weights) or the network
        runs, deadline = out / META / "runs", time.monotonic() + 120
        while len(list(runs.iterdir())) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None, "the run ended before it could be signalled"
        time.sleep(0.3)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == code, (sig, proc.returncode, err)
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        assert {p: (out / p).read_bytes() for p in outputs(out)} == before
        assert len(list((out / META / "runs").iterdir())) == 1  # the run's staging folder is gone


def test_mount_point_and_disk_full(tmpfs) -> None:
    mnt = tmpfs("64m")
    res = cli("process", CALIB, LEFT, RIGHT, "-o", mnt, "--method", "sgm")
    assert res.returncode == 0, res.stderr  # staging inside the mount point: no EXDEV
    assert "disparity.pfm" in outputs(mnt)
    tiny = tmpfs("1m", "tiny")
    (tiny / "keep.txt").write_text("x")
    line = one_line_error(cli("process", CALIB, LEFT, RIGHT, "-o", tiny, "--method", "sgm"), str(tiny),
                          "no space left")
    assert META not in line
    assert outputs(tiny) == {"keep.txt"}
