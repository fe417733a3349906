"""Time the whole ``stereopipe process --method sgm`` command against a bare OpenCV script, in one run.

Issue 13's acceptance: on a Middlebury 2014-Q pair (already rectified), the whole process (start-up,
imports, reading, rectification pass-through, SGM, depth, cloud, every output file) at most 3x a
bare OpenCV script doing imread, SGBM, reprojectImageTo3D and a binary PLY.

A third side, for attribution, runs the same command with ``report.html`` switched off
(``stereopipe.htmlreport.write_frame_report`` replaced by a no-op in the same interpreter).

All sides run as fresh interpreters (``python -m stereopipe process CALIB im0 im1 -o OUT --method sgm``
and ``python bare.py``), interleaved, ``--repeat`` times after one warm-up each (which writes the
bytecode cache, see main); the medians and their ratio are printed. The bare script (written to a
temporary folder, below) parses the same calib.txt by hand and uses the same SGBM parameters as
stereopipe's defaults (3-way, block 5, P1/P2 = 8/32·3·25, uniqueness 10, speckle 100/2, disp12 1,
numDisparities = ndisp rounded up to 16) on the images widened by ``numDisparities`` repeated edge
columns, as the default SGM's border padding (``SGMParams.pad_border``) does, then writes the finite
points with their colours as a binary float32 PLY.

Run: ``.venv/bin/python benchmarks/bench_process_lean.py [--scene Adirondack] [--repeat 5]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / ".." / "shared" / "data" / "middlebury2014_q"

BARE = r'''
import re, sys
import cv2
import numpy as np

calib, left, right, out = sys.argv[1:5]
text = open(calib).read()
num = lambda key: float(re.search(key + r"\s*=\s*([-\d.eE]+)", text).group(1))
cam0 = np.array([float(v) for v in re.search(r"cam0\s*=\s*\[([^\]]*)\]", text).group(1).replace(";", " ").split()])
f, cx, cy = cam0[0], cam0[2], cam0[5]
doffs, baseline, ndisp = num("doffs"), num("baseline") / 1000.0, int(num("ndisp"))
im0, im1 = cv2.imread(left), cv2.imread(right)
n = max(16, -(-ndisp // 16) * 16)
c = 3 * 5 * 5
sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=n, blockSize=5, P1=8 * c, P2=32 * c,
                             disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                             preFilterCap=63, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
wide = [cv2.copyMakeBorder(im, 0, 0, n, 0, cv2.BORDER_REPLICATE) for im in (im0, im1)]  # border padding
disp = sgbm.compute(*wide)[:, n:].astype(np.float32) / 16.0
Q = np.array([[1, 0, 0, -cx], [0, 1, 0, -cy], [0, 0, 0, f], [0, 0, 1 / baseline, doffs / baseline]])
pts = cv2.reprojectImageTo3D(disp, Q)
keep = (disp > 0) & np.isfinite(pts).all(axis=2)
xyz, rgb = pts[keep].astype(np.float32), im0[keep][:, ::-1]
vertex = np.empty(len(xyz), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                   ("red", "u1"), ("green", "u1"), ("blue", "u1")])
vertex["x"], vertex["y"], vertex["z"] = xyz.T
vertex["red"], vertex["green"], vertex["blue"] = rgb.T
with open(out, "wb") as fh:
    fh.write((f"ply\nformat binary_little_endian 1.0\nelement vertex {len(xyz)}\nproperty float x\n"
              "property float y\nproperty float z\nproperty uchar red\nproperty uchar green\n"
              "property uchar blue\nend_header\n").encode())
    fh.write(vertex.tobytes())
print(len(xyz), "points")
'''


def run(cmd: list[str], env: dict[str, str]) -> float:
    """Wall-clock seconds of ``cmd`` as a fresh process (it must succeed)."""
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    elapsed = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{res.stderr[-2000:]}")
    return elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="Adirondack", help="Middlebury 2014-Q scene folder name")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    scene = (DATA / args.scene).resolve()
    calib, left, right = (str(scene / n) for n in ("calib.txt", "im0.png", "im1.png"))
    with tempfile.TemporaryDirectory() as tmp:
        # Both sides run from compiled bytecode, as an installed package does (pip compiles it at
        # install time): the warm-up writes it into a private cache even where the environment says
        # PYTHONDONTWRITEBYTECODE (without it every run would compile stereopipe's ~80 modules again).
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env["PYTHONPYCACHEPREFIX"] = str(Path(tmp) / "pycache")
        bare = Path(tmp) / "bare.py"
        bare.write_text(BARE)
        argv = ["process", calib, left, right, "-o", str(Path(tmp) / "out"), "--method", "sgm"]
        argv_no_html = [*argv[:5], str(Path(tmp) / "out_no_html"), *argv[6:]]
        no_html = ("import stereopipe.htmlreport as h\nh.write_frame_report = lambda *a, **k: None\n"
                   f"from stereopipe.cli import main\nmain({argv_no_html!r})")
        sides = {
            "stereopipe process": [sys.executable, "-m", "stereopipe", *argv],
            "bare OpenCV script": [sys.executable, str(bare), calib, left, right, str(Path(tmp) / "bare.ply")],
            "process, no html": [sys.executable, "-c", no_html],
        }
        times: dict[str, list[float]] = {k: [] for k in sides}
        for cmd in sides.values():  # warm-up: page cache, compiled bytecode
            run(cmd, env)
        for _ in range(args.repeat):  # interleaved, so load changes hit both sides alike
            for name, cmd in sides.items():
                times[name].append(run(cmd, env))
        sizes = {"cloud.ply": (Path(tmp) / "out" / "cloud.ply").stat().st_size,
                 "bare.ply": (Path(tmp) / "bare.ply").stat().st_size}
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"scene {args.scene} ({scene}), {args.repeat} interleaved runs each, medians:")
    for name, v in times.items():
        print(f"  {name:20s} {med[name]:.3f} s   (runs: {', '.join(f'{t:.3f}' for t in v)})")
    bare_s = med["bare OpenCV script"]
    print(f"  ratio process / bare: {med['stereopipe process'] / bare_s:.2f}")
    print(f"  ratio process without report.html / bare: {med['process, no html'] / bare_s:.2f}")
    print(f"  files: stereopipe cloud.ply {sizes['cloud.ply']:,} B, bare PLY {sizes['bare.ply']:,} B")


if __name__ == "__main__":
    main()
