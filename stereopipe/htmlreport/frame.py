"""``report.html`` of one processed frame: what :func:`write_frame_report` shows and how it is computed."""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from stereopipe.cloud import colors_to_uint8, finite_points
from stereopipe.frame import StereoFrame
from stereopipe.htmlreport import figures as F
from stereopipe.htmlreport.page import Page, esc, href, legend, table
from stereopipe.results import Comparison

#: Colours of the filled-hole mask (RGB); measured pixels show the dimmed left image.
FILLED_COLOUR = (255, 0, 255)
NO_DISPARITY_COLOUR = (30, 90, 230)
#: Number of epipolar lines drawn across the rectified pair.
EPIPOLAR_LINES = 16


def epipolar_pair(left: np.ndarray, right: np.ndarray, vertical: bool = False,
                  lines: int = EPIPOLAR_LINES) -> np.ndarray:
    """The rectified pair side by side (one above the other for a vertical rig) with ``lines`` epipolar
    lines across both: rows for a horizontal rig, columns for a vertical one. H x W x 3 uint8 RGB."""
    pair = np.vstack([left, right]) if vertical else np.hstack([left, right])
    pair = np.ascontiguousarray(pair)
    h, w = left.shape[:2]
    extent = w if vertical else h
    thickness = max(1, round(max(pair.shape[:2]) / 1280))
    palette = [(255, 60, 60), (60, 220, 60), (70, 140, 255), (255, 210, 40)]
    for i, pos in enumerate(np.linspace(0, extent, lines + 2)[1:-1].round().astype(int)):
        colour = palette[i % len(palette)]
        if vertical:
            cv2.line(pair, (int(pos), 0), (int(pos), pair.shape[0] - 1), colour, thickness)
        else:
            cv2.line(pair, (0, int(pos)), (pair.shape[1] - 1, int(pos)), colour, thickness)
    return pair


def filled_mask(disparity: np.ndarray, confidence: np.ndarray | None, filled_fraction: float) -> np.ndarray:
    """H x W bool: pixels with a disparity that the matcher filled in rather than measured.

    The matchers give filled pixels confidence 0 (:mod:`stereopipe.matchers.sgm`), the same rule the
    disparity stage uses; with no filling reported (``filled_fraction`` 0) the mask is empty.
    """
    finite = np.isfinite(disparity)
    if confidence is None or filled_fraction <= 0:
        return np.zeros_like(finite)
    return finite & ~(np.nan_to_num(confidence) > 0)


def filled_image(left: np.ndarray, disparity: np.ndarray, filled: np.ndarray) -> np.ndarray:
    """The dimmed grey left image, :data:`FILLED_COLOUR` where filled, :data:`NO_DISPARITY_COLOUR` where no
    disparity (:func:`filled_layers` flattened into one H x W x 3 RGB image)."""
    base, mask = filled_layers(left, disparity, filled)
    covered = mask[..., 3] > 0
    base[covered] = mask[covered, :3]
    return base


def filled_layers(left: np.ndarray, disparity: np.ndarray, filled: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`filled_image` as two layers: the dimmed grey left image (H x W x 3, a photograph, for JPEG)
    and the H x W x 4 RGBA mask over it (exact colours, for PNG; transparent where measured)."""
    grey = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY) // 2 + 40
    base = cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB)
    mask = np.zeros((*disparity.shape, 4), np.uint8)
    mask[filled] = (*FILLED_COLOUR, 255)
    mask[~np.isfinite(disparity)] = (*NO_DISPARITY_COLOUR, 255)
    return base, mask


def error_legend() -> str:
    """The legend of :func:`stereopipe.evaluate.colour_error`'s colours (|d - gt| bins in px)."""
    from stereopipe.evaluate import ERROR_BINS, INVALID_COLOUR

    items, lower = [], 0.0
    for upper, colour in ERROR_BINS:
        items.append((colour, f"{lower:g}-{upper:g} px" if np.isfinite(upper) else f"> {lower:g} px"))
        lower = upper
    return legend([*items, (INVALID_COLOUR, "no disparity"), ((0, 0, 0), "no ground truth")])


def _pct(x: Any) -> str:
    return f"{100 * x:.1f} %" if isinstance(x, (int, float)) and np.isfinite(x) else "-"


def _summary_rows(report: Mapping[str, Any]) -> list[tuple[str, Any]]:
    depth = report.get("depth_stats_m") or {}
    disp = report.get("disparity_stats_px") or {}
    rect = (report.get("calibration") or {}).get("rectified") or {}
    rows: list[tuple[str, Any]] = [
        ("method", report.get("method")),
        ("why", report.get("method_reason")),
        ("measured disparity", _pct(report.get("measured_fraction"))),
        ("filled in (holes)", _pct(report.get("filled_fraction"))),
        ("disparity median (5-95 %)", f"{disp.get('median', float('nan')):.2f} px "
                                      f"({disp.get('p05', float('nan')):.2f} - {disp.get('p95', float('nan')):.2f})"),
        ("depth median (5-95 %)", f"{depth.get('median', float('nan')):.3f} m "
                                  f"({depth.get('p05', float('nan')):.3f} - {depth.get('p95', float('nan')):.3f})"),
        ("cloud points", report.get("cloud_points")),
    ]
    if report.get("mesh"):
        rows.append(("mesh", f"{report['mesh']['vertices']:,} vertices, {report['mesh']['triangles']:,} triangles"))
    if rect:
        size = rect.get("image_size") or ["?", "?"]
        rows += [
            ("rectified size", f"{size[0]} x {size[1]}"),
            ("focal", f"{rect.get('focal_px', float('nan')):.2f} px"),
            ("baseline", f"{rect.get('baseline_m', float('nan')):.4f} m"),
            ("doffs", f"{rect.get('doffs_px', float('nan')):.2f} px"),
            ("rig", f"{'vertical' if rect.get('vertical') else 'horizontal'}, first camera "
                    f"{rect.get('first_camera', '?')}{' (already rectified)' if rect.get('passthrough') else ''}"),
        ]
    rows.append(("total time", f"{(report.get('timings_s') or {}).get('total', float('nan')):.2f} s"))
    return rows


def _count(v: Any) -> Any:
    return int(v) if isinstance(v, (int, float)) and np.isfinite(v) else None


def metrics_table(metrics: Mapping[str, Any], name: str = "disparity") -> str:
    """HTML table of ground-truth metrics (one row per matcher in compare mode, else one named ``name``):
    EPE in px, rates in %."""
    nested = bool(metrics) and all(isinstance(v, Mapping) for v in metrics.values())
    per = dict(metrics) if nested else {name: metrics}
    keys = [k for k in next(iter(per.values()), {}) if k != "n_pixels"]

    def head(k: str) -> str:
        return "EPE (px)" if k == "epe" else f"{k} (%)"

    def value(k: str, v: Any) -> Any:
        if not isinstance(v, (int, float)) or not np.isfinite(v):
            return None
        return f"{float(v):.2f}" if k == "epe" else f"{100 * float(v):.1f}"

    rows = [[name, *(value(k, m.get(k)) for k in keys), _count(m.get("n_pixels"))] for name, m in per.items()]
    return table(["matcher", *map(head, keys), "pixels with GT"], rows)


def write_frame_report(frame: StereoFrame, report: Mapping[str, Any], path: str | os.PathLike,
                       gt: np.ndarray | None = None, plotly_js: str | None = None,
                       files: Iterable[str] | None = None) -> Path:
    """Write ``report.html`` for a processed frame; returns its path.

    Shows the summary and warnings, the rectified pair with epipolar lines, disparity (px) and depth (m)
    with colour bars, confidence and the filled-hole mask, both matchers and their agreement in compare
    mode, with ``gt`` (H x W ground-truth disparity, NaN unknown) the error maps and the metrics of
    ``report["disparity"]["metrics"]``, histograms, per-stage timings and a 3-D view of the cloud
    (at most :data:`~stereopipe.htmlreport.figures.MAX_CLOUD_POINTS` points). Self-contained: images are
    embedded (the rectified pair as JPEG, maps as PNG), plotly.js once, nothing is loaded from the
    network; with ``plotly_js`` (the relative URL of a local copy, e.g. ``"../plotly.min.js"`` in a
    sequence: :func:`stereopipe.htmlreport.page.write_plotly_js`) the page loads plotly.js from there.
    ``files``: the names the "Files" section links (default: the other files already in the folder; a
    writer that writes them at the same time as the page names them).
    """
    path = Path(path)
    name = frame.name or report.get("name") or "frame"
    page = Page(f"stereopipe: {name}", f"method {report.get('method')} - {report.get('method_reason') or ''}",
                plotly_js=plotly_js)
    left = frame.rectified_left if frame.rectified_left is not None else frame.left
    right = frame.rectified_right if frame.rectified_right is not None else frame.right
    fig_h = F.figure_height(left.shape[1], left.shape[0])
    disp_scale = (F.ColourScale.of(frame.disparity, "px", "turbo", hi=99.5, zero=True)
                  if frame.disparity is not None else None)

    _summary_section(page, frame, report)
    _pair_section(page, left, right, bool(frame.geometry is not None and frame.geometry.vertical))
    _maps_section(page, frame, report, left, disp_scale, fig_h)
    if frame.comparison is not None:
        _compare_section(page, frame.comparison, disp_scale, fig_h)
    metrics = (report.get("disparity") or {}).get("metrics")
    if gt is not None or metrics:
        _ground_truth_section(page, frame, report, gt, metrics, disp_scale, fig_h)
    _statistics_section(page, frame, report)
    _cloud_section(page, frame, left)
    _files_section(page, path, files)
    page.section("versions", "Versions", table(["library", "version"], list((report.get("versions") or {}).items()),
                                               text_columns=2))
    page.write(path)
    return path


def _summary_section(page: Page, frame: StereoFrame, report: Mapping[str, Any]) -> None:
    body = table(["", ""], _summary_rows(report), text_columns=2)
    if frame.warnings:
        items = "".join(f"<li>{esc(m)}</li>" for m in frame.warnings)
        body += f'<h3>Warnings</h3><ul class="warnings">{items}</ul>'
    else:
        body += "<p>No warnings.</p>"
    page.section("summary", "Summary", body)


def _pair_section(page: Page, left: np.ndarray, right: np.ndarray, vertical: bool) -> None:
    pair = epipolar_pair(left, right, vertical)
    direction = "columns (vertical rig)" if vertical else "rows"
    page.section("rectified", "Rectified pair", page.figure(
        F.image_figure(pair, "rectified first / second" if vertical else "rectified left | right", photo=True),
        "fig-rectified", height=F.figure_height(pair.shape[1], pair.shape[0], 1100),
        caption=f"Epipolar lines along image {direction}: a point lies on the same line in both images.",
    ))


def _maps_section(page: Page, frame: StereoFrame, report: Mapping[str, Any], left: np.ndarray,
                  disp_scale: F.ColourScale | None, fig_h: int) -> None:
    maps = []
    if frame.disparity is not None and disp_scale is not None:
        maps.append(page.figure(F.image_figure(disp_scale.colorize(frame.disparity), "disparity (px)", disp_scale),
                                "fig-disparity", fig_h, caption="Black: no disparity."))
    if frame.depth is not None:
        depth_scale = F.ColourScale.of(frame.depth, "m", "viridis")
        maps.append(page.figure(F.image_figure(depth_scale.colorize(frame.depth), "depth (m)", depth_scale),
                                "fig-depth", fig_h, caption="Depth along the optical axis; black: no depth."))
    if frame.confidence is not None:
        conf_scale = F.ColourScale(0.0, 1.0, "", "magma")
        maps.append(page.figure(F.image_figure(conf_scale.colorize(frame.confidence), "confidence", conf_scale),
                                "fig-confidence", fig_h, caption="Matcher confidence in [0, 1] (not a probability)."))
    if frame.disparity is not None:
        filled = filled_mask(frame.disparity, frame.confidence, float(report.get("filled_fraction") or 0.0))
        base, mask = filled_layers(left, frame.disparity, filled)
        maps.append(page.figure(
            F.image_figure(base, "filled-hole mask", photo=True, overlay=mask), "fig-filled", fig_h,
            caption=f"{100 * filled.mean():.1f} % filled in from neighbours (no measured match).",
            extra=legend([(FILLED_COLOUR, "filled in"), (NO_DISPARITY_COLOUR, "no disparity"),
                          ((128, 128, 128), "measured")])))
    if maps:
        page.section("maps", "Disparity, depth, confidence", f'<div class="grid">{"".join(maps)}</div>')


def _compare_section(page: Page, comparison: Comparison, disp_scale: F.ColourScale | None, fig_h: int) -> None:
    from stereopipe.preview import AGREE_COLOUR, DIFFER_COLOUR, colorize_agreement

    parts = []
    for mname, result in comparison.results.items():
        scale = disp_scale or F.ColourScale.of(result.disparity, "px", "turbo", hi=99.5, zero=True)
        parts.append(page.figure(F.image_figure(scale.colorize(result.disparity), f"{mname} disparity (px)", scale),
                                 f"fig-compare-{mname}", fig_h))
    if comparison.differs is not None and comparison.both_valid is not None:
        t = comparison.threshold
        parts.append(page.figure(
            F.image_figure(colorize_agreement(comparison.differs, comparison.both_valid), "agreement"),
            "fig-agreement", fig_h,
            extra=legend([(AGREE_COLOUR, f"both within {t:g} px"), (DIFFER_COLOUR, f"differ by more than {t:g} px"),
                          ((0, 0, 0), "either has no disparity")])))
    summary = comparison.summary()
    rows = [[k, v] for k, v in summary.items() if not isinstance(v, (dict, list))]
    rows += [[f"time {k} (s)", v] for k, v in summary.get("timings_s", {}).items()]
    rows += [[f"{k} failed", v] for k, v in summary.get("errors", {}).items()]
    page.section("compare", "Matchers compared",
                 f'<div class="grid">{"".join(parts)}</div>' + table(["", ""], rows, text_columns=1))


def _ground_truth_section(page: Page, frame: StereoFrame, report: Mapping[str, Any], gt: np.ndarray | None,
                          metrics: Mapping[str, Any] | None, disp_scale: F.ColourScale | None, fig_h: int) -> None:
    from stereopipe.evaluate import colour_error

    method = str(report.get("method") or "disparity")
    body = metrics_table(metrics, method) if metrics else ""
    if gt is not None and frame.disparity is not None and gt.shape == frame.disparity.shape:
        comparison = frame.comparison
        preds = ({n: r.disparity for n, r in comparison.results.items()} if comparison is not None
                 else {method: frame.disparity})
        scale = disp_scale or F.ColourScale.of(gt, "px", "turbo", hi=99.5, zero=True)
        parts = [page.figure(F.image_figure(scale.colorize(gt), "ground truth (px)", scale), "fig-gt", fig_h)]
        for i, (pname, pred) in enumerate(preds.items()):
            parts.append(page.figure(F.image_figure(colour_error(pred, gt), f"|d - gt| of {pname}"),
                                     f"fig-error-{i}", fig_h))
        body += f'<div class="grid">{"".join(parts)}</div>' + error_legend()
    elif gt is not None:
        body += f"<p>The ground truth ({gt.shape[1]}x{gt.shape[0]}) does not match the disparity's size.</p>"
    page.section("ground-truth", "Against ground truth", body)


def _statistics_section(page: Page, frame: StereoFrame, report: Mapping[str, Any]) -> None:
    plots = []
    if frame.disparity is not None:
        plots.append(page.figure(F.histogram_figure(frame.disparity, "disparity histogram", "px"),
                                 "fig-hist-disp", 340))
    if frame.depth is not None:
        plots.append(page.figure(F.histogram_figure(frame.depth, "depth histogram", "m"), "fig-hist-depth", 340))
    timings = {k: v for k, v in (report.get("timings_s") or {}).items() if k != "total"}
    if timings:
        plots.append(page.figure(F.timings_figure(timings), "fig-timings", 120 + 34 * len(timings)))
    if plots:
        page.section("statistics", "Histograms and timings", f'<div class="grid">{"".join(plots)}</div>')


def _cloud_section(page: Page, frame: StereoFrame, left: np.ndarray) -> None:
    points, colours = _cloud_points(frame, left)
    if points is None:
        return
    pts, cols = F.subsample_cloud(points, colours)
    if not len(pts):
        return
    total = int(finite_points(points).sum())
    page.section("cloud", "Point cloud", page.figure(
        F.cloud_figure(pts, cols, f"{len(pts):,} of {total:,} points"), "fig-cloud", 640,
        caption="Drag to rotate, scroll to zoom; metres in the rectified left camera's frame "
                "(x right, y down, z forward)."))


def _files_section(page: Page, path: Path, names: Iterable[str] | None = None) -> None:
    """Links to ``names``, or to the other files already in the report's folder."""
    if names is not None:
        files = sorted(n for n in names if n != path.name)
    elif path.parent.is_dir():
        files = sorted(p.name for p in path.parent.iterdir()
                       if p.is_file() and not p.name.startswith(".") and p.name != path.name)
    else:
        return
    if files:
        page.section("files", "Files", "<ul>" + "".join(
            f'<li><a href="{href(f)}">{esc(f)}</a></li>' for f in files) + "</ul>")


def _cloud_points(frame: StereoFrame, left: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The cloud's points and uint8 colours (the exported cloud when there is one, else the depth stage's
    points coloured by the rectified left image)."""
    cloud = frame.cloud
    if cloud is not None and len(cloud.points):
        pts = np.asarray(cloud.points, dtype=np.float32)
        cols = colors_to_uint8(cloud.colors) if cloud.colors is not None and len(cloud.colors) else None
        return pts, cols
    if frame.points is not None:
        return frame.points.reshape(-1, 3), colors_to_uint8(left.reshape(-1, 3))
    return None, None


__all__ = ["write_frame_report", "error_legend", "epipolar_pair", "filled_mask", "metrics_table"]
