"""Median depth of the point cloud `stereopipe process` builds vs the ground truth's, per Middlebury 2014 scene.

    .venv/bin/python benchmarks/cloud_median_depth.py [--method sgm] [--data ../shared/data/middlebury2014_q]

The ground-truth depth is computed by hand from calib.txt (Z = baseline * f / (d + doffs), mm -> m)
over the pixels with ground truth; the pipeline's is the median z of the cloud it writes (measured
pixels only) and of its depth map on the ground-truth pixels.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from calib import load_calibration
from calib.formats.middlebury import parse_values
from cfpnet.data.disparity_io import read_pfm
from stereopipe import Pipeline, StereoFrame, read_image


def calib_txt(path: Path) -> dict[str, float]:
    """The raw calib.txt numbers the hand formula needs: f (px), baseline (mm), doffs (px)."""
    vals = parse_values(path.read_text(), str(path))
    return {"f": float(vals["cam0"][0, 0]), "baseline_mm": vals["baseline"], "doffs": vals["doffs"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="sgm")
    ap.add_argument("--data", type=Path, default=Path("../shared/data/middlebury2014_q"))
    args = ap.parse_args()
    pipeline = Pipeline.default(method=args.method)
    print(f"{'scene':12s} {'GT median m':>11s} {'cloud median':>12s} {'rel':>7s} {'depth@GT px':>11s} {'rel':>7s}")
    rels = []
    for scene in sorted(p for p in args.data.iterdir() if (p / "calib.txt").is_file()):
        c = calib_txt(scene / "calib.txt")
        gt = read_pfm(scene / "disp0GT.pfm")
        gt_z = c["baseline_mm"] * c["f"] / (gt + c["doffs"]) / 1000.0
        frame = StereoFrame(read_image(scene / "im0.png"), read_image(scene / "im1.png"),
                            load_calibration(scene / "calib.txt"), name=scene.name)
        frame = pipeline(frame)
        cloud_z = np.asarray(frame.cloud.points)[:, 2]
        both = np.isfinite(gt_z) & np.isfinite(frame.depth)
        gt_med, cloud_med = float(np.nanmedian(gt_z)), float(np.median(cloud_z))
        at_gt = float(np.median(frame.depth[both]))
        rels.append(cloud_med / gt_med - 1)
        print(f"{scene.name:12s} {gt_med:11.3f} {cloud_med:12.3f} {rels[-1] * 100:+6.1f}% "
              f"{at_gt:11.3f} {(at_gt / float(np.median(gt_z[both])) - 1) * 100:+6.1f}%")
    print(f"mean |rel| of the cloud median: {np.mean(np.abs(rels)) * 100:.1f}%")


if __name__ == "__main__":
    main()
