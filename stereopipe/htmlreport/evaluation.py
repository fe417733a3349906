"""``report.html`` of ``stereopipe eval``: metrics per scene and family, a chart, and the error maps."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from stereopipe.htmlreport.frame import error_legend
from stereopipe.htmlreport.page import Markup, Page, esc, href, plotly_figure, png_data_uri, table

if TYPE_CHECKING:
    from stereopipe.evaluate import EvalReport

#: Width in pixels of the error-map thumbnails embedded in the eval report (each links its full-size PNG).
THUMBNAIL_WIDTH = 560


def _value(key: str, v: Any) -> str | None:
    """A metric for a table, as :func:`stereopipe.evaluate.format_table` shows it: EPE in px (2 decimals),
    fractions in percent (1 decimal), None (``-``) for NaN."""
    if not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        return None
    return f"{float(v):.2f}" if key == "epe" else f"{100 * float(v):.1f}"


def _heading(key: str) -> str:
    return "EPE px" if key == "epe" else f"{key} %"


def _rows(label: list[Any], data: dict[str, Any], keys: list[str]) -> list[list[Any]]:
    """One row per region that has values."""
    out = []
    for region in ("noc", "all"):
        vals = [_value(k, data.get(f"{k}_{region}")) for k in keys]
        if all(v is None for v in vals):
            continue
        out.append([*label, region, *vals])
        label = [""] * len(label)
    return out


def _thumbnail(png: Path) -> str | None:
    """A data URI of the PNG at ``png`` scaled to :data:`THUMBNAIL_WIDTH` (None if unreadable)."""
    import cv2

    from calib.image_file import read_image_file

    try:
        rgb = read_image_file(png)
    except Exception:  # a missing or unreadable map is left out of the page, not fatal
        return None
    h, w = rgb.shape[:2]
    if w > THUMBNAIL_WIDTH:
        rgb = cv2.resize(rgb, (THUMBNAIL_WIDTH, max(1, round(h * THUMBNAIL_WIDTH / w))), interpolation=cv2.INTER_AREA)
    return png_data_uri(rgb)


def write_eval_report(report: EvalReport, path: str | os.PathLike, maps_dir: str | os.PathLike | None = None) -> Path:
    """Write the HTML page of an :class:`~stereopipe.evaluate.EvalReport`; returns its path.

    Per-family and overall means, one row per scene and region (EPE in px, bad-t, D1 and density in %),
    a bar chart of bad-2 per scene, and the error maps that :func:`stereopipe.evaluate.evaluate` wrote
    under ``maps_dir/error_maps`` (default: the page's folder) as embedded thumbnails linking the
    full-size files, with the error colours' legend.
    """
    from cfpnet.metrics import METRIC_KEYS
    from stereopipe.evaluate import error_map_path

    path = Path(path)
    maps_root = Path(maps_dir) if maps_dir is not None else path.parent
    keys = list(METRIC_KEYS)
    rule = "invalid predictions count as bad" if report.invalid_as_bad else "invalid predictions left out"
    page = Page(f"stereopipe eval: {report.method}", f"{len(report.rows)} scenes; {rule}; "
                                                    "EPE over valid predictions; means weight scenes equally")
    head = ["family", "scenes", "time s", "region", *map(_heading, keys)]
    rows = []
    for fam, m in report.family_means.items():
        rows += _rows([fam, int(m.get("scenes", 0)), m.get("time_s")], m, keys)
    if report.mean:
        rows += _rows([Markup("<b>all</b>"), int(report.mean.get("scenes", 0)), report.mean.get("time_s")],
                      report.mean, keys)
    body = table(head, rows, text_columns=1)
    if report.errors:
        body += "<h3>Failed scenes</h3><ul>" + "".join(
            f'<li class="failed">{esc(e)}</li>' for e in report.errors) + "</ul>"
    page.section("means", "Means", body)

    scene_rows = []
    for r in report.rows:
        scene_rows += _rows([r["scene"], r["family"], f"{r['width']}x{r['height']}", r["max_disparity"],
                             r["time_s"]], r, keys)
    page.section("scenes", "Scenes", table(["scene", "family", "size", "ndisp", "time s", "region",
                                            *map(_heading, keys)], scene_rows, text_columns=3))
    if report.rows:
        page.section("chart", "bad-2 per scene", page.figure(_bad2_figure(report.rows), "fig-bad2", 420))

    thumbs = []
    for r in report.rows:
        png = error_map_path(maps_root, r["family"], r["scene"])
        uri = _thumbnail(png) if png.is_file() else None
        if uri is None:
            continue
        link = href(png.relative_to(maps_root).as_posix())
        thumbs.append(f'<div class="figure"><a href="{link}"><img class="plain" alt="{esc(r["scene"])}" '
                      f'src="{uri}"></a><p class="caption">{esc(r["family"])}/{esc(r["scene"])}</p></div>')
    if thumbs:
        page.section("error-maps", "Error maps", (
            '<p class="caption">Each panel: left image, ground truth (top right), prediction (bottom left) and '
            "|d - gt| (bottom right). Click a map for the full-size file.</p>"
            + error_legend()
            + f'<div class="grid">{"".join(thumbs)}</div>'))
    page.write(path)
    return path


def _bad2_figure(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Grouped bars: bad-2 (%) per scene, one colour per family (``all`` region, else ``noc``)."""
    data = []
    for fam in sorted({r["family"] for r in rows}):
        sel = [r for r in rows if r["family"] == fam]
        vals = []
        for r in sel:
            v = r.get("bad-2_all")
            if not isinstance(v, (int, float)) or not math.isfinite(float(v)):
                v = r.get("bad-2_noc")
            vals.append(100 * float(v) if isinstance(v, (int, float)) and math.isfinite(float(v)) else None)
        data.append({"type": "bar", "x": [str(r["scene"]) for r in sel], "y": vals, "name": str(fam)})
    layout = {"margin": {"l": 50, "r": 10, "t": 20, "b": 100}, "yaxis": {"title": {"text": "bad-2 %"}},
              "xaxis": {"tickangle": -45}}
    return plotly_figure(data, layout)
