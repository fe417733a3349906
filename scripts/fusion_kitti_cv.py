"""Two-fold cross-validation of the fusion model on the KITTI 2012 frames, from the training cache.

The 10 frames are training data of the shipped model, so they are scored by models trained without
them: ``FOLD_A`` (trained with ``--exclude`` frames 0-4) scores frames 0-4, ``FOLD_B`` frames 5-9.
The fused maps are refined as the matcher refines them (``--refine``, default the matcher's: the weighted
median guided by the left image, read from ``--data``; ``none`` needs no images). Prints the markdown table
of FUSION_CARD.md (bad-2 and D1 in %, over the ``disp_noc`` pixels):

    python scripts/fusion_kitti_cv.py runs/fusion_cache runs/fusion_foldA.safetensors runs/fusion_foldB.safetensors \
        --data ../shared/data/kitti2012
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cfpnet.metrics import bad_pixel_rate, d1_error  # noqa: E402
from stereopipe.config import DEFAULT_FUSION_REFINE  # noqa: E402
from stereopipe.fusion.features import Candidates  # noqa: E402
from stereopipe.fusion.matcher import fuse  # noqa: E402
from stereopipe.fusion.refine import REFINE_METHODS, refine_fused  # noqa: E402
from stereopipe.fusion.weights import load_fusion_file  # noqa: E402
from stereopipe.images import read_image  # noqa: E402


def bad2_d1(disparity: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """bad-2 and D1 (> 3 px and > 5 %) in % over the finite ``gt`` pixels (``cfpnet.metrics``)."""
    return 100 * bad_pixel_rate(disparity, gt, 2.0), 100 * d1_error(disparity, gt)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("cache", help="the --cache folder of python -m stereopipe.fusion.train")
    p.add_argument("fold_a", help="model trained without frames 000000-000004")
    p.add_argument("fold_b", help="model trained without frames 000005-000009")
    p.add_argument("--refine", choices=REFINE_METHODS, default=DEFAULT_FUSION_REFINE,
                   help=f"refinement of the fused maps [{DEFAULT_FUSION_REFINE}]")
    p.add_argument("--data", type=Path, default=None, help="the KITTI 2012 folder (left images, for --refine wmf)")
    args = p.parse_args(argv)
    if args.refine != "none" and args.data is None:
        p.error(f"--refine {args.refine} needs --data (the KITTI 2012 folder with training/image_0)")
    files = {"foldA": load_fusion_file(args.fold_a), "foldB": load_fusion_file(args.fold_b)}
    models = {fold: f[0] for fold, f in files.items()}
    gates = {fold: f[1] for fold, f in files.items()}
    if (gates["foldA"] is None) != (gates["foldB"] is None):
        p.error("one fold model has a gate and the other not")
    three = gates["foldA"] is not None  # a gate reads scenes cached with the third candidate (__c3 files)
    files = [f for f in sorted(Path(args.cache).glob("kitti2012__*.npz")) if f.stem.endswith("__c3") == three]
    if not files:
        raise SystemExit(f"fusion_kitti_cv: no kitti2012 scenes cached in {args.cache}")
    print("| frame | fold | SGM bad-2 | SGM D1 | network bad-2 | network D1 | fusion bad-2 | fusion D1 |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    rows = []
    for path in files:
        with np.load(path) as z:
            name, net, sgm, gt = str(z["name"]), z["net"], z["sgm"], z["gt"]
            features = z["features"].astype(np.float32)
            cand = Candidates(net, sgm, np.ones(net.shape, bool), np.ones(net.shape, bool),
                              z["coarse"] if three else None)
        fold = "foldA" if int(name[:6]) < 5 else "foldB"
        fused, conf, _ = fuse(models[fold], gates[fold], features, cand, (0.0, float(np.nanmax(gt)) + 64))
        if args.refine != "none":
            image = read_image(args.data / "training" / "image_0" / f"{name}.png")
            fused = refine_fused(fused, image, conf, args.refine)
        row = (*bad2_d1(sgm, gt), *bad2_d1(net, gt), *bad2_d1(fused, gt))
        rows.append(row)
        print(f"| {name} | {fold} | " + " | ".join(f"{x:.1f}" for x in row) + " |")
    mean = np.mean(rows, axis=0)
    print("| **mean** | | " + " | ".join(f"**{x:.1f}**" for x in mean) + " |")
    print(f"\nmean D1: fusion {mean[5]:.2f} %, SGM {mean[1]:.2f} % ({mean[5] / mean[1]:.2f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
