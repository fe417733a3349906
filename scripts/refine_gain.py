"""Where the fusion's refinement (the image-guided weighted median) gains: per held-out scene, bad-2 of the
fused map unrefined, refined, and refined only near low confidence or disparity steps.

    .venv/bin/python scripts/refine_gain.py $D/middlebury2001 $D/middlebury2003 $D/middlebury2014_q \\
        $D/eth3d $D/kitti2015 [--confidence 0.5] [--step 2] [--margin 5]

"Near" means within ``--margin`` px of a pixel whose fusion confidence is below ``--confidence`` or whose
3x3 disparity range exceeds ``--step`` px. Also prints the share of pixels that is, and the share of the
pixels the refinement fixes (bad-2 -> good) that have low confidence. All pixels with ground truth; a
missing prediction counts as bad.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cfpnet.data.detect import open_datasets  # noqa: E402
from stereopipe.evaluate import _as_rgb, choose_max_disparity, iter_loaders  # noqa: E402
from stereopipe.fusion.matcher import LearnedFusionMatcher, default_candidate_matchers  # noqa: E402
from stereopipe.fusion.refine import weighted_median  # noqa: E402


def bad2(disparity: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """H x W bool: more than 2 px off, or missing."""
    return (np.abs(np.nan_to_num(disparity, nan=np.inf) - gt) > 2.0) & valid


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("data", nargs="+", help="held-out dataset folders")
    p.add_argument("--confidence", type=float, default=0.5)
    p.add_argument("--step", type=float, default=2.0)
    p.add_argument("--margin", type=int, default=5)
    args = p.parse_args(argv)
    net, sgm = default_candidate_matchers()
    matcher = LearnedFusionMatcher(net, sgm, refine="none")
    datasets, _ = open_datasets(args.data)
    print("| scene | unrefined | refined | refined near | share near | fixes at low confidence |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    rows = []
    box = np.ones((2 * args.margin + 1,) * 2, np.uint8)
    for label, load in iter_loaders(datasets):
        sample = load()
        left, right = _as_rgb(sample["left"]), _as_rgb(sample["right"])
        result = matcher.match(left, right, None, choose_max_disparity(sample)[0])
        d0, low = result.disparity, result.confidence < args.confidence
        d1 = weighted_median(d0, left)
        filled = np.nan_to_num(d0)
        steps = cv2.dilate(filled, np.ones((3, 3))) - cv2.erode(filled, np.ones((3, 3))) > args.step
        near = cv2.dilate((low | steps).astype(np.uint8), box) > 0
        gt = np.asarray(sample["disparity"], np.float32)
        valid = np.asarray(sample["valid"]).astype(bool) & np.isfinite(gt)
        b0, b1 = bad2(d0, gt, valid), bad2(d1, gt, valid)
        fixed = b0 & ~b1
        row = (b0.sum() / valid.sum(), b1.sum() / valid.sum(), bad2(np.where(near, d1, d0), gt, valid).sum()
               / valid.sum(), near.mean(), (fixed & low).sum() / max(fixed.sum(), 1))
        rows.append(row)
        print(f"| {label} | " + " | ".join(f"{100 * x:.1f} %" for x in row) + " |", flush=True)
    print("| **mean** | " + " | ".join(f"**{100 * x:.2f} %**" for x in np.mean(rows, axis=0)) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
