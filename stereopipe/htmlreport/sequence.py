"""``index.html`` of a processed sequence: one row per frame, linking each frame's own report."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from stereopipe.htmlreport.page import Markup, Page, esc, href, table


def _pct(x: Any) -> Any:
    return 100 * float(x) if isinstance(x, (int, float)) else None


def write_sequence_index(summary: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """Write ``index.html`` for a sequence ``summary`` (what :func:`stereopipe.run.process_pairs` returns);
    returns its path. Each processed frame links ``<folder>/report.html``; failed frames show their error.
    Plain HTML (no script), self-contained."""
    path = Path(path)
    frames = list(summary.get("frames", []))
    page = Page("stereopipe: sequence", f"{summary.get('processed', 0)} of {len(frames)} frames processed, "
                                        f"{summary.get('failed', 0)} failed")
    rows = []
    for f in frames:
        folder = f.get("folder")
        label = esc(f.get("name", "?"))
        link = Markup(f'<a href="{href(folder)}/report.html">{label}</a>') if folder else Markup(label)
        if f.get("status") == "ok":
            notes = Markup("<br>".join(esc(w) for w in f.get("warnings", [])))
            rows.append([link, "ok", f.get("method"), _pct(f.get("valid_fraction")), _pct(f.get("filled_fraction")),
                         f.get("median_depth_m"), f.get("cloud_points"), notes])
        else:
            rows.append([link, Markup('<span class="failed">failed</span>'), "-", None, None, None, None,
                         Markup(f'<span class="failed">{esc(f.get("error", ""))}</span>')])
    body = table(["frame", "status", "method", "measured %", "filled %", "median depth (m)", "cloud points",
                  "warnings / error"], rows, text_columns=3)
    extra = []
    if isinstance(summary.get("total_s"), (int, float)):
        extra.append(f"total time {summary['total_s']:.1f} s")
    if summary.get("calibration"):
        extra.append(f"calibration {esc(summary['calibration'])}")
    if extra:
        body += f"<p>{'; '.join(extra)}.</p>"
    page.section("frames", "Frames", body)
    page.write(path)
    return path
