"""Validate a fusion model on the held-out scenes and store its record (what ``--method auto`` reads).

One pass per scene: the fusion matcher runs the network and SGM once, and its layers give the
network-alone and SGM maps, so the four columns (SGM, network, fusion, per-pixel oracle of the two)
come from the same runs. ``stereopipe eval --method fusion|sgm|cfpnet --no-fusion`` reproduces the
first three columns scene by scene.

    D=../shared/data
    python scripts/ship_fusion.py stereopipe/fusion/weights/fusion.safetensors \\
        $D/middlebury2001 $D/middlebury2003 $D/middlebury2014_q $D/eth3d $D/kitti2015 \\
        --table runs/fusion_table.md

``--extra`` scenes are scored and printed but not part of the record (e.g. scenes that trained the model;
the columns are all-pixel metrics, so a dataset with only non-occluded ground truth, like KITTI 2012 here,
prints nan: ``scripts/fusion_kitti_cv.py`` scores those frames).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cfpnet.data.detect import open_datasets  # noqa: E402
from stereopipe.config import DEFAULT_FUSION_REFINE  # noqa: E402
from stereopipe.evaluate import evaluate  # noqa: E402
from stereopipe.fusion.matcher import LearnedFusionMatcher, default_candidate_matchers  # noqa: E402
from stereopipe.fusion.refine import REFINE_METHODS  # noqa: E402
from stereopipe.fusion.weights import update_fusion_metadata  # noqa: E402
from stereopipe.matchers.base import MatchResult  # noqa: E402
from stereopipe.matchers.validation_record import ValidationRecord  # noqa: E402

METRIC = "bad-2_all"
COLUMNS = ("sgm", "cfpnet", "fusion", "oracle")
#: the table of a model with a gate also has its third candidate; its oracle is over all three
COLUMNS_THREE = ("sgm", "coarse_sgm", "cfpnet", "fusion", "oracle")
SHOWN = ("bad-1_all", "bad-2_all", "epe_all", "d1_all")


def oracle(maps: list[np.ndarray], gt: np.ndarray) -> np.ndarray:
    """Per pixel, whichever map is nearest the ground truth (the first on ties; an upper bound of
    selection)."""
    err = np.stack([np.nan_to_num(np.abs(m - gt), nan=np.inf) for m in maps])
    return np.take_along_axis(np.stack(maps), err.argmin(axis=0)[None], axis=0)[0]


def candidates(result: MatchResult, sample: dict[str, Any]) -> dict[str, np.ndarray]:
    """The candidates the fusion result holds (network, SGM and, for a model with a gate, coarse
    SGM) and their per-pixel oracle."""
    maps = {"cfpnet": result.layers["network"], "sgm": result.layers["sgm"]}
    if "coarse_sgm" in result.layers:
        maps["coarse_sgm"] = result.layers["coarse_sgm"]
    return {**maps, "oracle": oracle(list(maps.values()), np.asarray(sample["disparity"], np.float32))}


def columns(matcher: LearnedFusionMatcher) -> tuple[str, ...]:
    return COLUMNS_THREE if matcher.gate is not None else COLUMNS


def score_all(matcher: LearnedFusionMatcher, paths: list[str]) -> list[dict[str, Any]]:
    """One row per scene: ``{"scene", "time_s", "fusion": scores, "cfpnet": ..., "sgm": ..., "oracle": ...}``."""
    datasets, _ = open_datasets(paths)

    def show(row: dict[str, Any]) -> None:
        scores = {"fusion": row, **row["extra"]}
        print(f"{row['family']}/{row['scene']}: bad-2 % "
              + "  ".join(f"{n} {100 * scores[n][METRIC]:.1f}" for n in columns(matcher)), flush=True)

    report = evaluate(matcher, datasets, error_maps=False, progress=show, extra_maps=candidates)
    return [{"scene": f"{r['family']}/{r['scene']}", "time_s": r["time_s"],
             "fusion": {k: r[k] for k in r["extra"]["sgm"]}, **r["extra"]} for r in report.rows]


def table(rows: list[dict[str, Any]], cols: tuple[str, ...] = COLUMNS) -> str:
    head = "| scene | " + " | ".join(f"{c} {m.split('_')[0]}" for c in cols for m in SHOWN) + " |"
    lines = [head, "|---" * (1 + len(cols) * len(SHOWN)) + "|"]

    def fmt(v: float, m: str) -> str:  # epe in px, the rest in percent
        return "—" if not np.isfinite(v) else (f"{v:.2f}" if m.startswith("epe") else f"{100 * v:.1f}")

    for r in rows:
        lines.append(f"| {r['scene']} | " + " | ".join(fmt(r[c][m], m) for c in cols for m in SHOWN) + " |")
    mean = {c: {m: float(np.nanmean([r[c][m] for r in rows])) for m in SHOWN} for c in cols}
    lines.append("| **mean** | " + " | ".join(f"**{fmt(mean[c][m], m)}**" for c in cols for m in SHOWN) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("weights", help="the fusion .safetensors file (its metadata is rewritten)")
    p.add_argument("data", nargs="+", help="held-out dataset folders (the record's scenes)")
    p.add_argument("--extra", nargs="*", default=[], help="more folders, scored but not recorded")
    p.add_argument("--table", default=None, help="write the markdown tables here")
    p.add_argument("--dry-run", action="store_true", help="score only; leave the weights file alone")
    p.add_argument("--refine", choices=REFINE_METHODS, default=DEFAULT_FUSION_REFINE,
                   help=f"the refinement the record is measured with (stored with it) [{DEFAULT_FUSION_REFINE}]")
    args = p.parse_args(argv)
    net, sgm = default_candidate_matchers()
    matcher = LearnedFusionMatcher(net, sgm, args.weights, refine=args.refine)
    rows = score_all(matcher, args.data)
    extra = score_all(matcher, args.extra) if args.extra else []
    cols = columns(matcher)
    text = "## Held-out scenes\n\n" + table(rows, cols) + "\n"
    if extra:
        text += "\n## Other scenes (not in the record)\n\n" + table(extra, cols) + "\n"
    print(text)
    if args.table:
        Path(args.table).write_text(text)
    per = {c: {r["scene"]: r[c][METRIC] for r in rows} for c in COLUMNS}
    record = ValidationRecord.from_scores(
        METRIC, per["cfpnet"], per["sgm"], fusion=per["fusion"],
        command=f"python scripts/ship_fusion.py WEIGHTS --refine {args.refine} " + " ".join(args.data),
        tables={"rows": json.loads(json.dumps(rows, default=float)),
                "extra": json.loads(json.dumps(extra, default=float))})
    print(f"mean {METRIC} (%): fusion {100 * record.fusion_mean:.2f}  SGM {100 * record.sgm_mean:.2f}  "
          f"network {100 * record.cfpnet_mean:.2f}  (fusion/SGM {record.fusion_mean / record.sgm_mean:.3f})")
    if not args.dry_run:
        update_fusion_metadata(args.weights, validation=record.to_dict(), refine=args.refine)
        print(f"stored the record in {args.weights}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
