"""The network alone with its soft-argmin over a window around the most likely disparity, per radius.

    .venv/bin/python benchmarks/regression_window.py DATASET... [--weights FILE] [--radii 2 4 8 16]
    .venv/bin/python benchmarks/regression_window.py --time [--repeats 5] [--radii 4]

Runs ``CFPNetMatcher(weights, dtype="auto", regression_radius=R)`` (``R = "full"``: the expectation over
every disparity, the training objective, always measured first as the baseline) through
``stereopipe.evaluate`` on the given datasets (choose on the training families: Middlebury 2005/2006,
KITTI 2012) and prints the mean bad-2, bad-1, bad-0.5, EPE and D1 per radius, over all pixels where the
ground truth has them (non-occluded where it has only those, KITTI 2012), invalid = bad.

``--time``: the matcher's time on KITTI 2015 000046 padded to 1248x384 (``bench_fusion.pair``) searching 192
disparities, the full expectation (the baseline) and each radius interleaved ``--repeats`` times; medians
and their ratio.
"""

from __future__ import annotations

import argparse
import statistics
import time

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
    ap.add_argument("datasets", nargs="*")
    ap.add_argument("--weights", default=None, help="weights file or shipped name [the shipped default]")
    ap.add_argument("--radii", type=int, nargs="+", default=[2, 4, 8, 16])
    ap.add_argument("--time", action="store_true", help="time the matcher per radius instead")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    if args.time:
        return timing(args.weights, args.radii, args.repeats)
    if not args.datasets:
        ap.error("give DATASET paths, or --time")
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


def timing(weights: str | None, radii: list[int], repeats: int) -> None:
    """Median matcher time per radius against the full expectation, interleaved, on one KITTI pair."""
    from bench_fusion import pair

    left, right = pair()
    matchers = {r: CFPNetMatcher(weights, dtype="auto", regression_radius=r) for r in ["full", *radii]}
    matchers["full"].match(left, right, None, 192)  # warm-up
    times: dict[object, list[float]] = {r: [] for r in matchers}
    for _ in range(repeats):
        for r, m in matchers.items():
            t0 = time.perf_counter()
            m.match(left, right, None, 192)
            times[r].append(time.perf_counter() - t0)
    base = statistics.median(times["full"])
    print(f"1248x384, 192 disparities, {str(matchers['full'].dtype).replace('torch.', '')}, median of {repeats}")
    print("| radius | s | ratio to full |")
    print("| --- | ---: | ---: |")
    for r, t in times.items():
        print(f"| {r} | {statistics.median(t):.3f} | {statistics.median(t) / base:.3f} |")


if __name__ == "__main__":
    main()
