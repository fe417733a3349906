"""Ship a trained checkpoint as package weights, then attach its validation record against SGM.

Two steps, because the record must describe the file that is shipped (fp16-rounded), not the
training checkpoint:

    # 1. write cfpnet/weights/default.safetensors (+ .json) in float16 from a training checkpoint
    python scripts/ship_weights.py ship runs/default/checkpoints/step_0004400.safetensors
    # 2. evaluate the shipped file and SGM on the held-out scenes (MODEL_CARD.md has the commands) ...
    stereopipe eval --method cfpnet --no-fusion -o eval_cfpnet $H
    stereopipe eval --method cfpnet --fusion -o eval_fusion $H
    stereopipe eval --method sgm -o eval_sgm $H
    # 3. ... and store the two tables in the weights' metadata (what `--method auto` reads)
    python scripts/ship_weights.py record --cfpnet eval_cfpnet --sgm eval_sgm [--fusion eval_fusion]

``record`` rewrites only the metadata (the tensors are read and written back unchanged) and prints
the per-scene markdown table that MODEL_CARD.md shows.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cfpnet.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402
from cfpnet.hub import WEIGHTS_DIR  # noqa: E402
from stereopipe.config import CFPNET_SUBPIXEL  # noqa: E402
from stereopipe.matchers.cfpnet import REGRESSION_RADIUS_KEY, SEARCH_BINS_KEY, SUBPIXEL_KEY  # noqa: E402
from stereopipe.matchers.validation_record import ValidationRecord, ValidationRecordError  # noqa: E402

#: the deciding metric of ``--method auto``: bad-2 over all GT pixels, a missing prediction counted as bad
METRIC = "bad-2_all"
TABLE_METRICS = ("bad-1_all", "bad-2_all", "epe_all", "d1_all", "density_all")


def read_eval(folder: Path) -> dict[str, Any]:
    """``metrics.json`` written by ``stereopipe eval -o FOLDER``."""
    path = folder / "metrics.json"
    if not path.is_file():
        raise SystemExit(f"ship_weights: {path} not found (run `stereopipe eval ... -o {folder}` first)")
    doc = json.loads(path.read_text())
    if not doc.get("invalid_as_bad", False):
        raise SystemExit(f"ship_weights: {path} was evaluated with --invalid-ignored; the record needs invalid = bad")
    return doc


def per_scene(doc: dict[str, Any], metric: str) -> dict[str, float]:
    """``{"family/scene": value}`` of one metric (NaN where the scene has none)."""
    out = {}
    for row in doc["scenes"]:
        v = row.get(metric)
        out[f"{row['family']}/{row['scene']}"] = float("nan") if v is None else float(v)
    return out


def markdown_table(docs: dict[str, dict[str, Any]]) -> str:
    """Per-scene table: for each metric one column per method (rates in %, EPE in px)."""
    names = list(docs)
    scenes = list(per_scene(next(iter(docs.values())), METRIC))
    head = ["scene"] + [f"{n} {m.removesuffix('_all')}" for n in names for m in TABLE_METRICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def fmt(metric: str, v: float) -> str:
        return f"{v:.2f}" if metric.startswith("epe") else f"{100 * v:.1f}"

    cols = {(m, n): per_scene(docs[n], m) for m in TABLE_METRICS for n in names}
    for s in scenes:
        lines.append("| " + " | ".join([s] + [fmt(m, cols[(m, n)][s]) for n in names for m in TABLE_METRICS]) + " |")
    means = [fmt(m, sum(cols[(m, n)].values()) / len(scenes)) for n in names for m in TABLE_METRICS]
    lines.append("| **mean** | " + " | ".join(f"**{v}**" for v in means) + " |")
    return "\n".join(lines)


def ship(args: argparse.Namespace) -> None:
    model, config, meta = load_checkpoint(args.checkpoint)
    meta = dict(meta)
    meta.pop("validation", None)  # a record describes one file; it is attached after evaluating this one
    meta["source_checkpoint"] = str(args.checkpoint)
    meta[SEARCH_BINS_KEY] = args.search_bins  # what CFPNetMatcher(adaptive_bins=None) follows
    meta.pop(REGRESSION_RADIUS_KEY, None)
    if args.regression_radius is not None:  # what CFPNetMatcher(regression_radius=None) follows
        meta[REGRESSION_RADIUS_KEY] = args.regression_radius
    meta.pop(SUBPIXEL_KEY, None)
    if args.subpixel is not None:  # what CFPNetMatcher(subpixel=None) follows
        meta[SUBPIXEL_KEY] = args.subpixel
    target = args.out_dir / f"{args.name}.safetensors"
    save_checkpoint(target, model, config, meta, dtype=torch.float16)
    print(f"wrote {target} (float16, {sum(p.numel() for p in model.parameters()):,} parameters) from "
          f"{args.checkpoint}, step {meta.get('iterations')}")


def record(args: argparse.Namespace) -> None:
    target = args.out_dir / f"{args.name}.safetensors"
    model, config, meta = load_checkpoint(target)
    docs = {"CFP-Net": read_eval(args.cfpnet), "SGM": read_eval(args.sgm)}
    if args.fusion is not None:
        docs["fusion"] = read_eval(args.fusion)
    net, sgm = per_scene(docs["CFP-Net"], METRIC), per_scene(docs["SGM"], METRIC)
    fusion = per_scene(docs["fusion"], METRIC) if "fusion" in docs else None
    tables = {name: {m: per_scene(d, m) for m in TABLE_METRICS} for name, d in docs.items()}
    try:
        v = ValidationRecord.from_scores(METRIC, net, sgm, fusion=fusion, lower_is_better=True,
                                         command=args.command, tables=tables)
    except ValidationRecordError as exc:
        raise SystemExit(f"ship_weights: {exc}") from exc
    meta["validation"] = v.to_dict()
    if args.subpixel is not None:  # what CFPNetMatcher(subpixel=None) follows: the output the record measured
        meta[SUBPIXEL_KEY] = args.subpixel
    # the stored tensors are float16 already; writing them as float16 again is lossless
    save_checkpoint(target, model, config, meta, dtype=torch.float16)
    fused = f", fusion {100 * v.fusion_mean:.1f} %" if v.fusion_mean is not None else ""
    print(f"{target}: validation {METRIC} over {len(v.scenes)} scenes: CFP-Net {100 * v.cfpnet_mean:.1f} %, "
          f"SGM {100 * v.sgm_mean:.1f} %{fused}")
    print()
    print(markdown_table(docs))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--name", default="default", help="shipped name (cfpnet.load(NAME))")
    ap.add_argument("--out-dir", type=Path, default=WEIGHTS_DIR, help="weights folder (default: the package's)")
    sub = ap.add_subparsers(dest="step", required=True)
    s = sub.add_parser("ship", help="write NAME.safetensors in float16 from a training checkpoint")
    s.add_argument("checkpoint", type=Path)
    s.add_argument("--search-bins", choices=("full", "adaptive"), default="full",
                   help="how the matcher runs these weights by default: always all trained disparities, or "
                        "only the requested range (CFPNetMatcher adaptive_bins); the record must be "
                        "measured the same way [full]")
    s.add_argument("--regression-radius", type=int, default=None, metavar="R",
                   help="the matcher's soft-argmin window by default: +-R bins around the most likely "
                        "disparity (CFPNetMatcher regression_radius); the record must be measured the same "
                        "way [all bins]")
    s.add_argument("--subpixel", choices=CFPNET_SUBPIXEL, default=None,
                   help="the matcher's sub-pixel refinement by default (CFPNetMatcher subpixel; the shipped "
                        "weights: cost); the record must be measured the same way [none]")
    r = sub.add_parser("record", help="attach the validation record from two `stereopipe eval` folders")
    r.add_argument("--cfpnet", type=Path, required=True, help="eval folder of the shipped weights (--no-fusion)")
    r.add_argument("--sgm", type=Path, required=True, help="eval folder of SGM on the same scenes")
    r.add_argument("--fusion", type=Path, default=None, help="eval folder of --fusion (optional)")
    r.add_argument("--command", default="see MODEL_CARD.md", help="the eval command, stored in the record")
    r.add_argument("--subpixel", choices=CFPNET_SUBPIXEL, default=None,
                   help="the sub-pixel refinement the evaluations ran with, stored as the matcher's default "
                        "(metadata 'subpixel'; default: leave it as it is)")
    args = ap.parse_args(argv)
    (ship if args.step == "ship" else record)(args)


if __name__ == "__main__":
    main()
