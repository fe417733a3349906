"""The network alone with its soft-argmin over a window around the most likely disparity, per radius.

    .venv/bin/python benchmarks/regression_window.py DATASET... [--weights FILE] [--radii 2 4 8 16]

Runs ``CFPNetMatcher(weights, dtype="auto", regression_radius=R)`` (``R = "full"``: the expectation over
every disparity, the training objective, always measured first as the baseline) through
``stereopipe.evaluate`` on the given datasets (choose on the training families: Middlebury 2005/2006,
KITTI 2012) and prints the mean bad-2, bad-1, bad-0.5, EPE and D1 per radius, over all pixels where the
ground truth has them (non-occluded where it has only those, KITTI 2012), invalid = bad.
"""

from __future__ import annotations

import argparse

import numpy as np

from cfpnet.data.detect import open_datasets
from stereopipe.evaluate import evaluate
from stereopipe.matchers.cfpnet import CFPNetMatcher

METRICS = ("bad-2", "bad-1", "bad-0.5", "epe", "d1")


def means(rows: list[dict]) -> dict[str, float]:
    """Scene means of :data:`METRICS` (rates in %), each row on ``all`` where it has it, else ``noc``."""
    out = {}
    for m in METRICS:
        vals = [r[f"{m}_all"] if np.isfinite(r[f"{m}_all"]) else r[f"{m}_noc"] for r in rows]
        out[m] = float(np.mean(vals)) * (1.0 if m == "epe" else 100.0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("datasets", nargs="+")
    ap.add_argument("--weights", default=None, help="weights file or shipped name [the shipped default]")
    ap.add_argument("--radii", type=int, nargs="+", default=[2, 4, 8, 16])
    args = ap.parse_args()
    ds, problems = open_datasets(args.datasets)
    for p in problems:
        print("skipped:", p)
    print("| radius | " + " | ".join(METRICS) + " |")
    print("| --- |" + " ---: |" * len(METRICS))
    for r in ["full", *args.radii]:
        matcher = CFPNetMatcher(args.weights, dtype="auto", regression_radius=r)
        m = means(evaluate(matcher, ds, error_maps=False).rows)
        cells = [f"{m[k]:.3f}" if k == "epe" else f"{m[k]:.2f}" for k in METRICS]
        print(f"| {r} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
