"""Whether the network may run in bf16 by default on the CPU: per-scene bad-2 and EPE (all pixels) of two
``stereopipe eval --json`` runs, float32 vs bfloat16, against the rule of issue 13 (the held-out table may
move by at most 0.3 points of bad-2 and 0.02 px of EPE, per scene).

    D=../shared/data; H="$D/middlebury2001 $D/middlebury2003 $D/middlebury2014_q $D/eth3d $D/kitti2015"
    stereopipe eval --method cfpnet --no-fusion --dtype float32  --no-error-maps --json $H > fp32.json
    stereopipe eval --method cfpnet --no-fusion --dtype bfloat16 --no-error-maps --json $H > bf16.json
    python benchmarks/bf16_decision.py fp32.json bf16.json
"""

from __future__ import annotations

import json
import sys

MAX_BAD2_POINTS, MAX_EPE_PX = 0.3, 0.02


def main(fp32_path: str, bf16_path: str) -> int:
    runs = []
    for path in (fp32_path, bf16_path):
        with open(path) as fh:
            runs.append(json.load(fh)["metrics"]["scenes"])
    by_scene = [{(s["family"], s["scene"]): s for s in run} for run in runs]
    worst_b, worst_e, ok = 0.0, 0.0, True
    print("| scene | bad-2 fp32 % | bad-2 bf16 % | Δ points | EPE fp32 px | EPE bf16 px | Δ px "
          "| time fp32 s | time bf16 s |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for key, a in by_scene[0].items():
        b = by_scene[1][key]
        db = 100 * (b["bad-2_all"] - a["bad-2_all"])
        de = b["epe_all"] - a["epe_all"]
        worst_b, worst_e = max(worst_b, abs(db)), max(worst_e, abs(de))
        ok &= abs(db) <= MAX_BAD2_POINTS and abs(de) <= MAX_EPE_PX
        print(f"| {key[0]}/{key[1]} | {100 * a['bad-2_all']:.2f} | {100 * b['bad-2_all']:.2f} | {db:+.2f} | "
              f"{a['epe_all']:.3f} | {b['epe_all']:.3f} | {de:+.3f} | {a['time_s']:.2f} | {b['time_s']:.2f} |")
    t = [sum(s["time_s"] for s in run) for run in runs]
    print(f"\nworst |Δ bad-2| {worst_b:.2f} points (limit {MAX_BAD2_POINTS}), worst |Δ EPE| {worst_e:.3f} px "
          f"(limit {MAX_EPE_PX}); network time {t[0]:.1f} s -> {t[1]:.1f} s ({t[0] / t[1]:.2f}x)")
    print("decision:", "bf16 by default" if ok else "float32 stays the default")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
