"""Time the synthetic scene generator: seconds per 256x320 training sample (the default configuration).

Run: ``.venv/bin/python benchmarks/bench_synthetic.py [--samples 20]``

The first sample is left out (it loads the photographs the scenes are textured with). Training wants
well under 0.5 s per sample so that two data-loader workers keep up with a CPU training step.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from cfpnet.data.synthetic import SyntheticStereo


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=20)
    args = ap.parse_args()
    ds = SyntheticStereo(seed=0)
    ds[0]
    times = []
    for i in range(1, args.samples + 1):
        t0 = time.perf_counter()
        ds[i]
        times.append(time.perf_counter() - t0)
    print(
        f"{args.samples} samples of {ds[1]['left'].shape[-2]}x{ds[1]['left'].shape[-1]} on {os.cpu_count()} CPUs: "
        f"median {statistics.median(times):.3f} s, max {max(times):.3f} s per sample"
    )


if __name__ == "__main__":
    main()
