"""Where the default cloud's wrong points come from, per Middlebury 2014 scene (FUSION_CARD.md, "Confidence
and the point cloud").

    .venv/bin/python scripts/cloud_wrong_points.py [../shared/data/middlebury2014_q] [--min-confidence 0.5]

Runs the shipped fusion (refined, as ``process`` runs it) on each scene and, over the pixels with ground
truth whose confidence is at least ``--min-confidence`` (the cloud's default threshold; before the cloud's
flying-pixel filter), counts those more than 5 % off in depth: ``|d - d_gt| > 0.05 (d_gt + doffs)``, depth
being ``f B / (d + doffs)``. Of those it prints the share too near (``d > d_gt``) and the share for which
each candidate (network, SGM, SGM at half resolution) or any of them is within the same 5 %.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cfpnet.data.disparity_io import read_pfm  # noqa: E402
from stereopipe.fusion.matcher import LearnedFusionMatcher, default_candidate_matchers  # noqa: E402
from stereopipe.images import read_image  # noqa: E402

DEFAULT = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "middlebury2014_q"


def within(d: np.ndarray, truth: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """H x W bool: ``d`` (NaN: no) within ``tol`` px of ``truth``."""
    return np.abs(np.nan_to_num(d, nan=1e9) - truth) <= tol


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("folder", nargs="?", type=Path, default=DEFAULT, help="Middlebury 2014 scenes (calib.txt ...)")
    p.add_argument("--min-confidence", type=float, default=0.5)
    args = p.parse_args(argv)
    scenes = sorted(f for f in args.folder.iterdir() if (f / "calib.txt").is_file()) if args.folder.is_dir() else []
    if not scenes:
        p.error(f"no Middlebury 2014 scenes (folders with calib.txt) in {args.folder}")
    matcher = LearnedFusionMatcher(*default_candidate_matchers())
    print("| scene | kept pixels wrong | of them too near | network right | SGM right | half-res SGM right "
          "| any right |\n| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for scene in scenes:
        calib = (scene / "calib.txt").read_text()
        doffs = float(re.search(r"doffs\s*=\s*([-\d.]+)", calib).group(1))
        ndisp = int(re.search(r"ndisp\s*=\s*(\d+)", calib).group(1))
        left, right = read_image(scene / "im0.png"), read_image(scene / "im1.png")
        result = matcher.match(left, right, None, ndisp)
        gt = read_pfm(scene / "disp0GT.pfm").astype(np.float32)
        has = np.isfinite(gt)
        truth = np.where(has, gt, 0.0)
        tol = 0.05 * (truth + doffs)
        kept = has & np.isfinite(result.disparity) & (result.confidence >= args.min_confidence)
        wrong = kept & ~within(result.disparity, truth, tol)
        n = max(int(wrong.sum()), 1)
        rights = {k: within(result.layers[k], truth, tol) & wrong
                  for k in ("network", "sgm", "coarse_sgm") if k in result.layers}
        anyr = np.zeros_like(wrong)
        for r in rights.values():
            anyr |= r
        near = wrong & (np.nan_to_num(result.disparity) > truth)
        shares = [100 * rights[k].sum() / n if k in rights else float("nan") for k in ("network", "sgm", "coarse_sgm")]
        cells = [100 * wrong.sum() / max(kept.sum(), 1), 100 * near.sum() / n, *shares, 100 * anyr.sum() / n]
        print(f"| {scene.name} | " + " | ".join(f"{c:.1f} %" for c in cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
