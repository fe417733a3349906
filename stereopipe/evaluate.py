"""Run any :class:`~stereopipe.matchers.base.Matcher` over dataset scenes and score it against ground truth.

>>> from cfpnet.data.detect import open_datasets
>>> from stereopipe.matchers import make_matcher
>>> datasets, _ = open_datasets(["middlebury2014_q"])                     # doctest: +SKIP
>>> report = evaluate(make_matcher("sgm"), datasets)                        # doctest: +SKIP
>>> print(format_table(report))                                            # doctest: +SKIP

Per scene: the matcher gets the left/right images as ``H x W x 3`` uint8 RGB and a search bound (see
:func:`choose_max_disparity`); metrics (:func:`cfpnet.metrics.compute_metrics`) are computed on the
``all`` region (every pixel with ground truth) and on ``noc`` (non-occluded) where the dataset has
it. Means are over scenes, each scene weighted equally (the Middlebury convention), per family and
overall; a scene without a region is left out of that region's mean.
"""

from __future__ import annotations

import csv
import math
import os
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cfpnet.metrics import METRIC_KEYS, compute_metrics
from stereopipe.errors import MatcherError
from stereopipe.export.atomic import atomic_path
from stereopipe.export.images import write_image
from stereopipe.jsonsafe import to_json
from stereopipe.matchers.base import Matcher, MatchResult
from stereopipe.matchers.range import disparity_range
from stereopipe.preview import colorize_disparity
from stereopipe.sparsification import FRACTIONS, sparsification

REGIONS = ("noc", "all")
#: Search bounds (number of disparities) by family where the dataset states none per scene.
FAMILY_NDISP = {"kitti2012": 192, "kitti2015": 192}
#: Error-map colour bins: upper bound of |error| in px and RGB colour.
ERROR_BINS: tuple[tuple[float, tuple[int, int, int]], ...] = (
    (0.5, (0, 48, 96)),
    (1.0, (40, 120, 180)),
    (2.0, (80, 200, 200)),
    (3.0, (120, 200, 80)),
    (4.0, (230, 200, 40)),
    (8.0, (240, 120, 30)),
    (math.inf, (200, 30, 30)),
)
INVALID_COLOUR = (255, 0, 255)  # magenta: ground truth exists but the matcher gave no disparity


@dataclass
class EvalReport:
    """Result of :func:`evaluate`.

    Attributes:
        rows: one dict per scene: ``scene``, ``family``, ``width``, ``height``, ``max_disparity``,
            ``max_disparity_source``, ``time_s``, ``noc_source`` and ``<metric>_<region>`` for every
            metric of :data:`cfpnet.metrics.METRIC_KEYS` and region (NaN where the region is missing).
        mean: the per-scene mean of every numeric column over all scenes.
        family_means: the same per family.
        method: the matcher's name; ``invalid_as_bad``: the rule used.
    """

    rows: list[dict[str, Any]]
    mean: dict[str, float]
    family_means: dict[str, dict[str, float]]
    method: str
    invalid_as_bad: bool = True
    errors: list[str] = field(default_factory=list)


def choose_max_disparity(sample: dict[str, Any], requested: int | None = None) -> tuple[int, str]:
    """The search bound (number of disparities, a multiple of 16) to give the matcher, and its source.

    The product's rule (:func:`stereopipe.matchers.range.disparity_range`: ``requested``, else the
    scene's stated ``ndisp`` when plausible, clamped to half the width) with the benchmark's knowledge
    in place of its width / 4 default: the family convention (KITTI: 192), else the ground-truth
    range, ``1.1 * max(gt) + 1``.
    """
    width = int(sample["left"].shape[-1])
    meta = sample.get("meta", {})
    fallback: tuple[float, str] | None = None
    gt = np.asarray(sample["disparity"])
    if meta.get("family") in FAMILY_NDISP:
        fallback = (FAMILY_NDISP[meta["family"]], "family default")
    elif np.isfinite(gt).any():
        fallback = (1.1 * float(np.nanmax(gt)) + 1, "ground-truth range")
    rng = disparity_range(width, max_disparity=requested, ndisp=meta.get("ndisp"), fallback=fallback)
    return rng.num_disparities, rng.source


def iter_loaders(scenes: Iterable[Any]) -> Iterator[tuple[str, Callable[[], dict[str, Any]]]]:
    """``(label, load)`` for each scene of a dataset, a list of datasets, or a list of sample dicts."""
    if hasattr(scenes, "__getitem__") and hasattr(scenes, "scenes"):
        scenes = [scenes]
    for item in scenes:
        if isinstance(item, dict):
            yield str(item.get("meta", {}).get("name", "?")), (lambda s=item: s)
        else:
            names = [
                getattr(sc, "name", str(i)) for i, sc in enumerate(getattr(item, "scenes", range(len(item))))
            ]
            family = getattr(item, "family", "?")
            for i in range(len(item)):
                yield f"{family}/{names[i]}", (lambda d=item, j=i: d[j])


def _as_rgb(t: Any) -> np.ndarray:
    """``3 x H x W`` uint8 tensor/array -> ``H x W x 3`` uint8 numpy."""
    arr = t.numpy() if hasattr(t, "numpy") else np.asarray(t)
    if arr.dtype != np.uint8:
        arr = np.clip(np.rint(arr * 255.0), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(arr.transpose(1, 2, 0))


def score_scene(pred: np.ndarray, sample: dict[str, Any], invalid_as_bad: bool = True) -> dict[str, float]:
    """``<metric>_<region>`` columns of one prediction (``H x W`` float, NaN invalid) on a sample.

    A region the sample lacks gives NaN columns; so does ``all`` when the ground truth covers only
    non-occluded pixels (``meta["gt_region"] == "noc"``, KITTI 2012 without ``disp_occ``), where it
    would only repeat ``noc`` under a misleading name.
    """
    gt = np.asarray(sample["disparity"], dtype=np.float32)
    out: dict[str, float] = {}
    noc_only = sample.get("meta", {}).get("gt_region") == "noc"  # e.g. KITTI 2012 without disp_occ
    for region in REGIONS:
        mask = sample["masks"].get(region)
        if mask is None or (region == "all" and noc_only):
            m = dict.fromkeys((*METRIC_KEYS, "n_pixels"), math.nan)
        else:
            m = compute_metrics(pred, gt, np.asarray(mask), invalid_as_bad)
        for k, v in m.items():
            out[f"{k}_{region}"] = v
    return out


def _means(rows: list[dict[str, Any]]) -> dict[str, float]:
    keys = [k for k in rows[0] if isinstance(rows[0][k], (int, float)) and not isinstance(rows[0][k], bool)]
    out: dict[str, float] = {}
    for k in keys:
        vals = [
            float(r[k]) for r in rows if isinstance(r.get(k), (int, float)) and math.isfinite(float(r[k]))
        ]
        out[k] = float(np.mean(vals)) if vals else math.nan
    out["scenes"] = float(len(rows))
    return out


def evaluate(
    matcher: Matcher,
    scenes: Iterable[Any],
    *,
    max_disparity: int | None = None,
    invalid_as_bad: bool = True,
    out_dir: str | os.PathLike | None = None,
    error_maps: bool = True,
    progress: Callable[[dict[str, Any]], None] | None = None,
    on_error: str = "raise",
    extra_maps: Callable[[MatchResult, dict[str, Any]], Mapping[str, np.ndarray]] | None = None,
) -> EvalReport:
    """Run ``matcher`` on every scene and score it.

    Args:
        matcher: anything with ``match(left, right, geometry, max_disparity) -> MatchResult``.
        scenes: a dataset, a list of datasets, or sample dicts (see :mod:`cfpnet.data.datasets.base`).
        max_disparity: force one search bound for every scene (default: :func:`choose_max_disparity`).
        invalid_as_bad: count pixels without a prediction as bad (default) or leave them out.
        out_dir: if given, per-scene error maps go to ``out_dir/error_maps/<family>/<scene>.png``.
        progress: called with each finished row.
        on_error: ``"raise"`` (default), or ``"skip"``: a scene that cannot be read or matched (a
            project error: bad file, matcher failure) is left out and its message kept in ``errors``.
        extra_maps: ``(result, sample) -> {name: H x W disparity}``: more maps of each scene (e.g. the
            candidates a fusion result holds in ``layers``), scored like the prediction into
            ``row["extra"][name]``.

    Raises:
        MatcherError: the matcher returned a disparity map of the wrong shape.
    """
    from cfpnet.errors import CFPNetError
    from stereopipe.errors import StereopipeError

    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
    rows: list[dict[str, Any]] = []
    errors: list[str] = []
    method = getattr(matcher, "name", type(matcher).__name__)
    for label, load in iter_loaders(scenes):
        try:
            row = _evaluate_one(matcher, method, load(), max_disparity, invalid_as_bad, out_dir, error_maps,
                                extra_maps)
        except (StereopipeError, CFPNetError) as exc:
            if on_error == "raise":
                raise
            errors.append(f"{label}: {exc}")
            continue
        rows.append(row)
        if progress is not None:
            progress(row)
    if not rows:
        return EvalReport([], {}, {}, method, invalid_as_bad, errors)
    families = sorted({r["family"] for r in rows})
    return EvalReport(
        rows=rows,
        mean=_means(rows),
        family_means={f: _means([r for r in rows if r["family"] == f]) for f in families},
        method=method,
        invalid_as_bad=invalid_as_bad,
        errors=errors,
    )


def _evaluate_one(
    matcher: Matcher,
    method: str,
    sample: dict[str, Any],
    max_disparity: int | None,
    invalid_as_bad: bool,
    out_dir: str | os.PathLike | None,
    error_maps: bool,
    extra_maps: Callable[[MatchResult, dict[str, Any]], Mapping[str, np.ndarray]] | None = None,
) -> dict[str, Any]:
    """Match and score one sample (and write its error map); returns its row."""
    meta = sample["meta"]
    if not any(np.asarray(mask).any() for mask in sample["masks"].values()):
        from cfpnet.errors import DatasetError

        raise DatasetError("the ground truth has no valid pixel (all NaN, inf or <= 0): nothing to score")
    left, right = _as_rgb(sample["left"]), _as_rgb(sample["right"])
    h, w = left.shape[:2]
    ndisp, source = choose_max_disparity(sample, max_disparity)
    t0 = time.perf_counter()
    result = matcher.match(left, right, None, ndisp)
    elapsed = time.perf_counter() - t0
    pred = np.asarray(result.disparity, dtype=np.float32)
    if pred.shape != (h, w):
        raise MatcherError(
            f"{method}: returned a {pred.shape} disparity for the {w}x{h} scene {meta['name']}"
        )
    row: dict[str, Any] = {
        "scene": meta["name"],
        "family": meta["family"],
        "width": w,
        "height": h,
        "max_disparity": ndisp,
        "max_disparity_source": source,
        "time_s": elapsed,
        **score_scene(pred, sample, invalid_as_bad),
        "noc_source": meta.get("noc_source"),
    }
    sp = sparsification(pred, np.asarray(result.confidence, dtype=np.float32), np.asarray(sample["disparity"]),
                        np.asarray(sample["valid"]).astype(bool))
    row.update(sparsification_auc=sp["auc"], sparsification_ause=sp["ause"], sparsification=sp["curve"])
    if extra_maps is not None:
        row["extra"] = {name: score_scene(np.asarray(m, dtype=np.float32), sample, invalid_as_bad)
                        for name, m in extra_maps(result, sample).items()}
    if out_dir is not None and error_maps:
        write_error_map(
            error_map_path(out_dir, meta["family"], meta["name"]),
            left,
            pred,
            np.asarray(sample["disparity"]),
            ndisp,
        )
    return row


# ---------------------------------------------------------------------------------------- output


def error_map_path(out_dir: str | os.PathLike, family: str, scene: str) -> Path:
    """Where :func:`evaluate` writes a scene's error map: ``out_dir/error_maps/<family>/<scene>.png``
    (a ``/`` in the scene name becomes ``__``)."""
    return Path(out_dir) / "error_maps" / family / f"{str(scene).replace('/', '__')}.png"


def colour_error(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """``H x W x 3`` uint8 RGB error image: :data:`ERROR_BINS` colours where there is ground truth,
    :data:`INVALID_COLOUR` where the prediction is missing, black where there is no ground truth."""
    out = np.zeros((*gt.shape, 3), np.uint8)
    has_gt = np.isfinite(gt)
    ok = has_gt & np.isfinite(pred)
    err = np.where(ok, np.abs(np.nan_to_num(pred) - np.nan_to_num(gt)), np.inf)
    lower = 0.0
    for upper, colour in ERROR_BINS:
        out[ok & (err >= lower) & (err < upper)] = colour
        lower = upper
    out[has_gt & ~np.isfinite(pred)] = INVALID_COLOUR
    return out


def write_error_map(
    path: Path, left_rgb: np.ndarray, pred: np.ndarray, gt: np.ndarray, max_disparity: float
) -> None:
    """Write a 2x2 panel PNG: left image, ground truth / prediction (colour scale 0 .. ``max_disparity``),
    error (see :func:`colour_error`)."""
    top = np.hstack([left_rgb, colorize_disparity(gt, max_disparity)])
    bottom = np.hstack([colorize_disparity(pred, max_disparity), colour_error(pred, gt)])
    write_image(np.vstack([top, bottom]), path)


def _fmt(v: Any, pct: bool) -> str:
    if not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        return "-"
    return f"{100 * v:.1f}" if pct else f"{v:.2f}"


def _heading(key: str) -> str:
    """Table heading of a metric key: EPE in px, the rates in percent (``bad-2`` -> ``>2%``)."""
    if key == "epe":
        return "EPE"
    if key.startswith("bad-"):
        return f">{key.removeprefix('bad-')}%"
    return {"d1": "D1%", "density": "dens%"}.get(key, key)


_HEADINGS = {k: _heading(k) for k in METRIC_KEYS}


def format_table(report: EvalReport) -> str:
    """A plain-text table: one line per scene and region, then per-family and overall means.

    EPE in pixels (over valid predictions); bad-t, D1 and density in percent.
    """
    head = ["scene", "family", "size", "ndisp", "time s", "region", *(_HEADINGS[k] for k in METRIC_KEYS)]
    lines: list[list[str]] = []

    def add(name: str, family: str, size: str, nd: str, t: str, row: dict[str, Any]) -> None:
        for region in REGIONS:
            if not math.isfinite(float(row.get(f"epe_{region}", math.nan))) and not math.isfinite(
                float(row.get(f"density_{region}", math.nan))
            ):
                continue
            vals = [_fmt(row.get(f"{k}_{region}"), k != "epe") for k in METRIC_KEYS]
            lines.append([name, family, size, nd, t, region, *vals])
            name = family = size = nd = t = ""

    for r in report.rows:
        add(
            str(r["scene"]),
            r["family"],
            f"{r['width']}x{r['height']}",
            str(r["max_disparity"]),
            f"{r['time_s']:.2f}",
            r,
        )
    sep_at = [len(lines)]
    for fam, m in report.family_means.items():
        add(f"mean ({int(m['scenes'])})", fam, "", "", f"{m['time_s']:.2f}", m)
    if report.mean:
        add(
            f"MEAN ({int(report.mean['scenes'])})", "all", "", "", f"{report.mean['time_s']:.2f}", report.mean
        )
    widths = [max(len(h), *(len(row[i]) for row in lines)) if lines else len(h) for i, h in enumerate(head)]

    def fmt(cells: list[str]) -> str:
        return "  ".join(
            c.ljust(wd) if i < 6 else c.rjust(wd) for i, (c, wd) in enumerate(zip(cells, widths, strict=True))
        )

    out = [fmt(head), "  ".join("-" * wd for wd in widths)]
    for i, row in enumerate(lines):
        if i in sep_at:
            out.append("  ".join("-" * wd for wd in widths))
        out.append(fmt(row))
    rule = "invalid predictions count as bad" if report.invalid_as_bad else "invalid predictions left out"
    out.append(f"method {report.method}; {rule}; EPE over valid predictions; means weight scenes equally")
    curve = mean_sparsification(report.rows)
    if curve:
        pts = ", ".join(f"{round(100 * f)}% {curve[i]:.1f}" for i, f in enumerate(FRACTIONS) if i in (0, 4, 9, 14, 19))
        out.append(f"sparsification (bad-2 % of pixels kept by confidence, scene mean): {pts}; "
                   f"AUC {report.mean.get('sparsification_auc', math.nan):.2f}, "
                   f"AUSE {report.mean.get('sparsification_ause', math.nan):.2f} (0: a perfect ranking)")
    return "\n".join(out)


def mean_sparsification(rows: list[dict[str, Any]]) -> list[float]:
    """The scene-mean sparsification curve (bad-2 % at each of ``FRACTIONS``), [] if no row has one."""
    curves = [r["sparsification"] for r in rows if len(r.get("sparsification") or []) == len(FRACTIONS)]
    return [float(v) for v in np.mean(curves, axis=0)] if curves else []


def write_report(report: EvalReport, out_dir: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``metrics.csv`` (one row per scene, then the means) and ``metrics.json``; returns both paths."""
    out = Path(out_dir)
    csv_path, json_path = out / "metrics.csv", out / "metrics.json"
    fields = [k for k in report.rows[0] if k != "sparsification"] if report.rows else ["scene"]
    with atomic_path(csv_path) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        for r in report.rows:
            writer.writerow(r)
        for fam, m in report.family_means.items():
            writer.writerow({**m, "scene": "mean", "family": fam})
        if report.mean:
            writer.writerow({**report.mean, "scene": "mean", "family": "all"})
    doc = {
        "method": report.method,
        "invalid_as_bad": report.invalid_as_bad,
        "units": "epe in pixels (over valid predictions); bad-t, d1, density as fractions; time_s seconds",
        "scenes": report.rows,
        "family_means": report.family_means,
        "mean": report.mean,
        "sparsification": {"fractions": list(FRACTIONS), "mean_curve": mean_sparsification(report.rows),
                           "error": "bad-2 % of the ground-truth pixels kept, most confident first"},
    }
    with atomic_path(json_path) as tmp:
        tmp.write_text(to_json(doc))
    return csv_path, json_path
