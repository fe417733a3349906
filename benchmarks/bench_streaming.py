"""Throughput of a 50-frame sequence: overlapped frames (the default) against one frame after another.

The sequence is made from real data: the Middlebury 2014 quarter-size pair of ``--scene`` (from
``../shared/data``), un-rectified through a synthetic rig with barrel distortion (k1 = -0.25) and a
2-degree relative rotation so that rectification resamples; frame ``i`` shifts the rectified pair by a
few pixels (the same on both sides, disparities unchanged) and changes its brightness a little, so no two
frames are alike. The frames are PNG files in ``L/`` and ``R/`` of a temporary folder with the rig as a
stereopipe YAML calibration: what ``stereopipe process CALIB L R`` takes for a sequence.

Both runs call :func:`stereopipe.run.process_pairs` (what ``process`` runs) in this process with the same
configuration (the default stages with ``--method``, SGM by default), ``overlap`` off and on,
alternately ``--repeat`` times after a warm-up of each. The script prints the wall time and frames per
second of each, their ratio, and checks that the two output folders are identical: every file byte for
byte, except that ``report.json`` and the HTML pages are compared without what differs between any two
runs (:data:`VOLATILE_KEYS`: timings, and with CFP-Net the free memory its size check saw; the
per-stage time figure and "N.NN s" texts).
"CPU cores used" is the process's CPU time (all threads) over the wall time: what the machine gave the
run (overlapping the steps can only help where that can grow).

Run: ``.venv/bin/python benchmarks/bench_streaming.py [--frames 50] [--repeat 1] [--scene Piano]
[--method sgm|cfpnet]``
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from calib.io import save_calibration
from calib.model import StereoCalibration
from stereopipe.config import ProcessConfig
from stereopipe.output_dir import committed_run
from stereopipe.run import process_pairs

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / ".." / "shared" / "data" / "middlebury2014_q"


def synthetic_rig(width: int, height: int, baseline_m: float) -> StereoCalibration:
    """A rig of the scene's image size with barrel distortion and a small relative rotation."""
    f = 0.9 * width
    K1 = np.array([[f, 0, width / 2 + 2.3], [0, f, height / 2 - 1.3], [0, 0, 1]])
    K2 = np.array([[f * 1.004, 0, width / 2 - 3.9], [0, f * 1.004, height / 2 + 2.4], [0, 0, 1]])
    D1 = np.array([-0.25, 0.08, 0.0005, -0.0003, -0.01])
    D2 = np.array([-0.24, 0.07, -0.0004, 0.0002, -0.008])
    R = cv2.Rodrigues(np.deg2rad([0.8, -1.5, 0.6]))[0]
    T = np.array([-baseline_m, 0.002, 0.001])
    return StereoCalibration(K1, D1, K2, D2, R, T, (width, height), source="synthetic benchmark rig")


def write_sequence(scene: Path, folder: Path, frames: int) -> tuple[Path, list[tuple[Path, Path]]]:
    """The calibration file and the (left, right) PNG pairs of the sequence (module docstring)."""
    ims = []
    for name in ("im0.png", "im1.png"):
        img = cv2.imread(str(scene / name), cv2.IMREAD_COLOR)
        if img is None:
            raise SystemExit(f"missing {scene / name}: this benchmark needs ../shared/data")
        ims.append(img)
    h, w = ims[0].shape[:2]
    baseline_mm = float(re.search(r"baseline\s*=\s*([\d.]+)", (scene / "calib.txt").read_text()).group(1))
    calib = synthetic_rig(w, h, baseline_mm / 1000.0)
    R1, R2, P1, P2, *_ = cv2.stereoRectify(calib.K1, calib.D1, calib.K2, calib.D2, (w, h), calib.R,
                                           calib.T.reshape(3, 1))
    grid = np.stack(np.meshgrid(np.arange(w), np.arange(h)), axis=-1).reshape(-1, 1, 2).astype(np.float64)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-6)
    maps = [cv2.undistortPoints(grid, K, D, None, Rr, P, crit).reshape(h, w, 2).astype(np.float32)
            for K, D, Rr, P in ((calib.K1, calib.D1, R1, P1), (calib.K2, calib.D2, R2, P2))]
    calib_path = save_calibration(calib, folder / "rig.yaml")
    (folder / "L").mkdir()
    (folder / "R").mkdir()
    pairs = []
    for i in range(frames):
        dx, dy, gain = (i % 7) - 3, (i % 5) - 2, 0.94 + 0.12 * ((i * 37) % 11) / 10
        shift = np.float32([[1, 0, dx], [0, 1, dy]])
        paths = []
        for side, img, m in (("L", ims[0], maps[0]), ("R", ims[1], maps[1])):
            moved = cv2.warpAffine(img, shift, (w, h), borderMode=cv2.BORDER_REFLECT)
            moved = np.clip(moved.astype(np.float32) * gain, 0, 255).astype(np.uint8)
            raw = cv2.remap(moved, m[..., 0], m[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            path = folder / side / f"frame_{i:03d}.png"
            cv2.imwrite(str(path), raw)
            paths.append(path)
        pairs.append((paths[0], paths[1]))
    return calib_path, pairs


#: report fields that differ from run to run (timings; the free memory the network's check saw) or by design
VOLATILE_KEYS = ("timings_s", "timings", "time_s", "total_s", "frames_per_second", "memory_limit_bytes", "overlap")


def _strip(data: object) -> object:
    """A report without its :data:`VOLATILE_KEYS`."""
    if isinstance(data, dict):
        return {k: _strip(v) for k, v in data.items() if k not in VOLATILE_KEYS}
    if isinstance(data, list):
        return [_strip(v) for v in data]
    return data


def _html_without_timings(text: str) -> str:
    """report.html / index.html without the per-stage time figure and the "N.NN s" texts."""
    text = re.sub(r'Plotly\.newPlot\("fig-timings".*?</script>', "", text, flags=re.S)
    return re.sub(r"\d+(?:\.\d+)? s\b", "", text)


def differences(a: Path, b: Path) -> list[str]:
    """Output files that differ between two run folders (module docstring); [] when identical."""
    a, b = committed_run(a), committed_run(b)  # the folders OUT's links point into
    assert a is not None and b is not None
    files_a = {p.relative_to(a) for p in a.rglob("*") if p.is_file()}
    files_b = {p.relative_to(b) for p in b.rglob("*") if p.is_file()}
    out = [f"only in one run: {p}" for p in sorted(files_a ^ files_b)]
    for rel in sorted(files_a & files_b):
        x, y = (a / rel).read_bytes(), (b / rel).read_bytes()
        if rel.name == "report.json":
            same = _strip(json.loads(x)) == _strip(json.loads(y))
        elif rel.suffix == ".html":
            same = _html_without_timings(x.decode()) == _html_without_timings(y.decode())
        else:
            same = x == y
        if not same:
            out.append(f"differs: {rel}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--repeat", type=int, default=1, help="timed runs of each mode (after a warm-up)")
    ap.add_argument("--scene", default="Piano", help="a scene of ../shared/data/middlebury2014_q")
    ap.add_argument("--method", default="sgm", choices=["sgm", "cfpnet"])
    args = ap.parse_args()

    base = ProcessConfig()
    base = base.replace(pipeline=base.pipeline.override("disparity", method=args.method))
    with tempfile.TemporaryDirectory(prefix="bench_streaming_") as tmp:
        root = Path(tmp)
        calib_path, pairs = write_sequence(DATA / args.scene, root, args.frames)
        w, h = cv2.imread(str(pairs[0][0])).shape[1::-1]
        print(f"{args.frames} frames of {w}x{h} ({args.scene}, synthetic distorted rig), method {args.method}")

        def run(overlap: bool, tag: str) -> tuple[float, float]:
            """Wall seconds and CPU seconds (this process, all threads) of one run."""
            out = root / f"out_{tag}"
            c0, t0 = os.times(), time.perf_counter()
            summary = process_pairs(calib_path, pairs, out, base.replace(overlap=overlap))
            wall, c1 = time.perf_counter() - t0, os.times()
            assert summary["overlap"] is overlap, "overlap needs more than one CPU"
            return wall, (c1.user - c0.user) + (c1.system - c0.system)

        load0 = os.getloadavg()[0]
        warm = [run(False, "warm_seq")[0], run(True, "warm_ovl")[0]]  # imports, maps, first-run caches
        seq_r, ovl_r = [], []
        for r in range(args.repeat):
            seq_r.append(run(False, f"seq{r}"))
            ovl_r.append(run(True, f"ovl{r}"))
        seq, ovl = statistics.median(t for t, _ in seq_r), statistics.median(t for t, _ in ovl_r)
        seq_cores = statistics.median(c / t for t, c in seq_r)
        ovl_cores = statistics.median(c / t for t, c in ovl_r)
        load1 = os.getloadavg()[0]
        diffs = differences(root / "out_seq0", root / "out_ovl0")
        n_files = sum(p.is_file() for p in committed_run(root / "out_ovl0").rglob("*"))
        failed = sum(f["status"] != "ok" for f in json.loads((root / "out_ovl0" / "report.json").read_text())["frames"])

    print(f"warm-up: sequential {warm[0]:.2f} s, overlapped {warm[1]:.2f} s")
    print()
    print(f"machine: {os.cpu_count()} CPUs, load average {load0:.2f} before, {load1:.2f} after")
    print()
    print("| mode | wall s (median) | frames/s | CPU cores used | ratio |")
    print("| --- | ---: | ---: | ---: | ---: |")
    print(f"| sequential (`overlap: false`) | {seq:.2f} | {args.frames / seq:.2f} | {seq_cores:.2f} | 1.00 |")
    print(f"| overlapped (default) | {ovl:.2f} | {args.frames / ovl:.2f} | {ovl_cores:.2f} | {seq / ovl:.2f} |")
    print()
    print(f"runs: sequential {', '.join(f'{t:.2f}' for t, _ in seq_r)} s; "
          f"overlapped {', '.join(f'{t:.2f}' for t, _ in ovl_r)} s")
    print(f"failed frames: {failed}")
    if diffs:
        print("outputs differ:\n  " + "\n  ".join(diffs[:20]))
        sys.exit(1)
    print(f"outputs identical: {n_files} files (byte for byte; report.json and the HTML pages without timings)")


if __name__ == "__main__":
    main()
