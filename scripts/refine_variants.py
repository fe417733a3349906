"""Refinements of the fused map compared on real scenes: bad-2 and bad-1 of the unrefined fused map after
each variant of the weighted median (``stereopipe.fusion.refine``), scene means per family.

    .venv/bin/python scripts/refine_variants.py DATA... [--fold FILE:SCENE,SCENE,...]... [--default FILE]

Each scene is fused once (``LearnedFusionMatcher(refine="none")``) by the fusion file ``--fold`` names it
in (its name without the family, e.g. ``Aloe`` or ``000003_10``), else by ``--default`` (the shipped file):
for cross-validation on training families, name each scene's fold model, which was trained without it
(``scripts/fusion_middlebury_cv.sh``, the KITTI folds of ``scripts/candidate_network.sh``). All pixels
with ground truth; a missing prediction counts as bad. Prints, per variant, the scene means per family and
over all scenes; FUSION_CARD.md, "Heavier refinement", has the tables it printed.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cfpnet.data.detect import open_datasets  # noqa: E402
from cfpnet.metrics import bad_pixel_rate  # noqa: E402
from stereopipe.evaluate import _as_rgb, choose_max_disparity, iter_loaders  # noqa: E402
from stereopipe.fusion.matcher import LearnedFusionMatcher, default_candidate_matchers  # noqa: E402
from stereopipe.fusion.refine import weighted_median  # noqa: E402


def passes(n: int, **kw: float | str) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """``n`` passes of the weighted median with the options ``kw``."""
    def run(d: np.ndarray, image: np.ndarray, confidence: np.ndarray) -> np.ndarray:
        for _ in range(n):
            d = weighted_median(d, image, **kw)
        return d
    return run


def confident_voters(threshold: float, **kw: float | str) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """One pass in which only the pixels with the fusion's confidence >= ``threshold`` vote."""
    def run(d: np.ndarray, image: np.ndarray, confidence: np.ndarray) -> np.ndarray:
        return weighted_median(d, image, voters=confidence >= threshold, **kw)
    return run


VARIANTS: dict[str, Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]] = {
    "none": passes(0),
    "radius 5, one pass (shipped)": passes(1),
    "radius 5, two passes": passes(2),
    "radius 5, three passes": passes(3),
    "radius 7": passes(1, radius=7),
    "radius 9": passes(1, radius=9),
    "radius 4, two passes": passes(2, radius=4),
    "radius 5, colour scale 40": passes(1, sigma=40.0),
    **{f"radius 5, weight {w}": passes(1, weight=w) for w in ("iv1", "iv2", "cos", "jac")},
    **{f"radius 5, voters with confidence >= {t:g}": confident_voters(t) for t in (0.2, 0.35, 0.5, 0.7)},
    "radius 7, voters with confidence >= 0.35": confident_voters(0.35, radius=7),
    "radius 7, voters with confidence >= 0.5": confident_voters(0.5, radius=7),
    "radius 9, voters with confidence >= 0.5": confident_voters(0.5, radius=9),
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("data", nargs="+", help="dataset folders")
    p.add_argument("--fold", action="append", default=[], metavar="FILE:SCENE,...",
                   help="fuse these scenes (names without the family) with this fusion file")
    p.add_argument("--default", type=Path, default=None, help="fusion file for the other scenes [shipped]")
    args = p.parse_args(argv)
    file_of: dict[str, Path | None] = {}
    for item in args.fold:
        path, sep, names = item.rpartition(":")
        if not sep or not path or not names:
            p.error(f"--fold: expected FILE:SCENE,SCENE,..., got {item!r}")
        file_of.update({n: Path(path) for n in names.split(",") if n})
    matchers: dict[Path | None, LearnedFusionMatcher] = {}
    scores: dict[str, dict[str, list[tuple[float, float]]]] = {}
    datasets, _ = open_datasets(args.data)
    for label, load in iter_loaders(datasets):
        family, name = label.split("/", 1)
        weights = file_of.get(name, args.default)
        if weights not in matchers:
            net, sgm = default_candidate_matchers()
            matchers[weights] = LearnedFusionMatcher(net, sgm, weights=weights, refine="none")
        sample = load()
        left, right = _as_rgb(sample["left"]), _as_rgb(sample["right"])
        result = matchers[weights].match(left, right, None, choose_max_disparity(sample)[0])
        fused, confidence = result.disparity, result.confidence
        gt = np.asarray(sample["disparity"], np.float32)
        valid = np.asarray(sample["valid"]).astype(bool) & np.isfinite(gt)
        for variant, run in VARIANTS.items():
            out = run(fused, left, confidence)
            row = (100 * bad_pixel_rate(out, gt, 2.0, valid), 100 * bad_pixel_rate(out, gt, 1.0, valid))
            scores.setdefault(variant, {}).setdefault(family, []).append(row)
        print(f"{label} ({weights.name if weights else 'shipped'})", file=sys.stderr, flush=True)
    families = sorted(next(iter(scores.values())))
    print("| refinement | " + " | ".join(f"{f} bad-2 / bad-1 %" for f in families) + " | all scenes |")
    print("| --- |" + " --- |" * (len(families) + 1))
    for variant, by_family in scores.items():
        cells = [np.mean(by_family[f], axis=0) for f in families]
        cells.append(np.mean([row for f in families for row in by_family[f]], axis=0))
        print(f"| {variant} | " + " | ".join(f"{b2:.2f} / {b1:.2f}" for b2, b1 in cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
