"""The network's time when it searches only the requested range (``CFPNetMatcher(adaptive_bins=True)``).

    .venv/bin/python benchmarks/bench_search_bins.py [--weights FILE] [--repeats 3] [--threads 2]

A real pair (KITTI 2015 000046, 1242x375, padded by edge replication to 1248x384) matched by the same
weights (default: the shipped ones; a 192-disparity file shows the full effect) with every requested
range of ``--ranges``, interleaved ``--repeats`` times, each with the full volume (``adaptive_bins=False``,
the baseline measured in the same run) and with the adaptive one. Prints the medians and their ratio.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from bench_fusion import pair

from stereopipe.matchers.cfpnet import CFPNetMatcher


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default=None, help="weights file or shipped name [the shipped default]")
    ap.add_argument("--ranges", type=int, nargs="+", default=[32, 64, 96, 192])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    left, right = pair()
    full = CFPNetMatcher(args.weights, dtype="auto", adaptive_bins=False)
    adaptive = CFPNetMatcher(args.weights, dtype="auto", adaptive_bins=True)
    full.match(left, right, None, 32)  # warm-up
    times: dict[tuple[str, int], list[float]] = {}
    bins: dict[int, int] = {}
    for _ in range(args.repeats):
        for r in args.ranges:
            for name, m in (("full", full), ("adaptive", adaptive)):
                t0 = time.perf_counter()
                res = m.match(left, right, None, r)
                times.setdefault((name, r), []).append(time.perf_counter() - t0)
                if name == "adaptive":
                    bins[r] = int(res.info["network_bins"])
    trained = int(full.config.max_disparity)
    print(f"{full.weights}: {trained} trained disparities; 1248x384, {args.threads} threads, "
          f"{str(full.dtype).replace('torch.', '')}, median of {args.repeats}")
    print("| requested range px | bins searched | full volume s | adaptive s | ratio |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    for r in args.ranges:
        f, a = statistics.median(times[("full", r)]), statistics.median(times[("adaptive", r)])
        print(f"| {r} | {bins[r]} | {f:.3f} | {a:.3f} | {a / f:.2f} |")


if __name__ == "__main__":
    main()
