"""The network alone with its disparity refined against the full-resolution matching cost, per setting.

    .venv/bin/python benchmarks/subpixel_refine.py DATASET... [--radii 1] [--windows 5 9 11] [--gaps 0.01 0.02]
    .venv/bin/python benchmarks/subpixel_refine.py --time [--repeats 5]

Runs the shipped network once per scene with ``subpixel="none"`` (its windowed soft-argmin as is, the
baseline), then :func:`stereopipe.matchers.subpixel.refine_against_cost` with each radius, cost window and gap on
its output, and prints the scene means of bad-1, bad-2, EPE and D1 per family over the pixels the
dataset gives ground truth for (invalid = bad; the search range as ``stereopipe eval`` chooses it).
Choose on the training families (Middlebury 2005/2006, KITTI 2012); MODEL_CARD.md, "Sub-pixel
refinement", has the tables.

``--time``: the refinement's time on KITTI 2015 000046 padded to 1248x384 (``bench_fusion.pair``) at the
shipped setting, against the network's match on the same pair (medians of ``--repeats``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from cfpnet.data.detect import open_datasets
from cfpnet.metrics import bad_pixel_rate, d1_error, epe
from stereopipe.evaluate import _as_rgb, choose_max_disparity, iter_loaders
from stereopipe.matchers.cfpnet import CFPNetMatcher
from stereopipe.matchers.subpixel import SUBPIXEL_MIN_GAP, SUBPIXEL_RADIUS, SUBPIXEL_WINDOW, refine_against_cost


def scores(d: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> tuple[float, float, float, float]:
    """bad-1 %, bad-2 %, EPE px (valid predictions) and D1 % over ``valid`` (a missing prediction is bad;
    ``cfpnet.metrics``)."""
    return (100 * bad_pixel_rate(d, gt, 1.0, valid), 100 * bad_pixel_rate(d, gt, 2.0, valid), epe(d, gt, valid),
            100 * d1_error(d, gt, valid))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("datasets", nargs="*")
    ap.add_argument("--radii", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--windows", type=int, nargs="+", default=[5, 9, 11])
    ap.add_argument("--gaps", type=float, nargs="+", default=[0.0, 0.01, 0.02, 0.04, 0.06])
    ap.add_argument("--time", action="store_true", help="time the refinement against the network instead")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    net = CFPNetMatcher(None, dtype="auto", subpixel="none")
    if args.time:
        timing(net, args.repeats)
        return
    if not args.datasets:
        ap.error("give dataset folders (or --time)")
    settings = [(r, win, g) for r in args.radii for win in args.windows for g in args.gaps]
    rows: dict[str, dict[str, list[tuple[float, ...]]]] = {}
    datasets, _ = open_datasets(args.datasets)
    for label, load in iter_loaders(datasets):
        family = label.split("/", 1)[0]
        sample = load()
        left, right = _as_rgb(sample["left"]), _as_rgb(sample["right"])
        d = net.match(left, right, None, choose_max_disparity(sample)[0]).disparity
        gt = np.asarray(sample["disparity"], np.float32)
        valid = np.asarray(sample["valid"]).astype(bool) & np.isfinite(gt)
        out = rows.setdefault(family, {})
        out.setdefault("none", []).append(scores(d, gt, valid))
        for r, win, g in settings:
            refined = refine_against_cost(d, left, right, r, g, win)
            out.setdefault(f"radius {r}, window {win}, gap {g:g}", []).append(scores(refined, gt, valid))
    for family, by in rows.items():
        print(f"\n{family} ({len(by['none'])} scenes): bad-1 %, bad-2 %, EPE px, D1 %")
        print("| refinement | bad-1 % | bad-2 % | EPE px | D1 % |\n| --- | ---: | ---: | ---: | ---: |")
        for name, vals in by.items():
            b1, b2, epe, d1 = np.mean(vals, axis=0)
            print(f"| {name} | {b1:.2f} | {b2:.2f} | {epe:.3f} | {d1:.2f} |")


def timing(net: CFPNetMatcher, repeats: int) -> None:
    from bench_fusion import pair

    left, right = pair()
    d = net.match(left, right, None, 192).disparity
    refine_against_cost(d, left, right)
    t_net, t_ref = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        d = net.match(left, right, None, 192).disparity
        t1 = time.perf_counter()
        refine_against_cost(d, left, right, SUBPIXEL_RADIUS, SUBPIXEL_MIN_GAP, SUBPIXEL_WINDOW)
        t_net.append(t1 - t0)
        t_ref.append(time.perf_counter() - t1)
    med = statistics.median
    print(f"384x1248, median of {repeats}: network {med(t_net):.3f} s, refinement {med(t_ref):.3f} s "
          f"({med(t_ref) / med(t_net):.3f}x the network)")


if __name__ == "__main__":
    main()
