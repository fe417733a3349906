"""``stereopipe --help`` and ``stereopipe info`` start-up against ``python -c "import click"``, fresh
interpreters, interleaved, medians (issue 12: at most 3x).

    python benchmarks/bench_cli_startup.py [--repeat 15]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
COMMANDS = {
    "python -c 'import click'": [sys.executable, "-c", "import click"],
    "stereopipe --help": [sys.executable, "-m", "stereopipe", "--help"],
    "stereopipe info calib.txt": [sys.executable, "-m", "stereopipe", "info", str(REPO / "examples/teddy/calib.txt")],
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15)
    args = ap.parse_args()
    times: dict[str, list[float]] = {k: [] for k in COMMANDS}
    for _ in range(args.repeat):
        for name, cmd in COMMANDS.items():
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True, cwd=REPO)
            times[name].append(time.perf_counter() - t0)
    base = statistics.median(times["python -c 'import click'"])
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"{name:32s} {med * 1000:7.1f} ms   {med / base:5.2f}x")


if __name__ == "__main__":
    main()
