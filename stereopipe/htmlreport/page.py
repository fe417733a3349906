"""A self-contained HTML page: sections, tables, embedded PNG images and plotly figures.

Everything the page needs is inside the file: images are ``data:image/png;base64`` URIs, the style is
inline and plotly.js (when a figure is added) is embedded once in ``<head>``; nothing is fetched from
the network, so the page works offline and keeps working when copied elsewhere.
"""

from __future__ import annotations

import base64
import html
import math
import os
from collections.abc import Iterable, Sequence
from typing import Any
from urllib.parse import quote

import cv2
import numpy as np

from stereopipe.export.atomic import atomic_path

#: Longest side, in pixels, of an image embedded in a report (larger ones are downscaled for display).
DISPLAY_MAX_SIDE = 1280

#: Plotly's per-figure options: no logo, resizing with the window.
PLOTLY_CONFIG = {"displaylogo": False, "responsive": True}

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0; color: #222;
       background: #f6f7f9; }
header { background: #1f2a38; color: #fff; padding: 14px 24px; }
header h1 { margin: 0; font-size: 1.4em; }
header p { margin: 4px 0 0; color: #c8d0da; }
nav { padding: 6px 24px; background: #e9edf2; font-size: 0.9em; }
nav a { margin-right: 14px; color: #1f4f8a; text-decoration: none; }
main { padding: 8px 24px 40px; }
section { background: #fff; border: 1px solid #dde2e8; border-radius: 6px; margin: 16px 0; padding: 10px 18px; }
section h2 { font-size: 1.15em; margin: 6px 0 10px; }
.grid { display: grid; grid-template-columns: repeat(auto-fill, minmax(520px, 1fr)); gap: 12px; }
.figure { min-width: 0; overflow: hidden; }
.caption { font-size: 0.85em; color: #555; margin: 2px 0 8px; }
table { border-collapse: collapse; font-size: 0.88em; margin: 6px 0 10px; }
th, td { border: 1px solid #dde2e8; padding: 3px 8px; text-align: right; }
th { background: #eef1f5; }
td.text, th.text { text-align: left; }
.warnings li { color: #8a4b00; }
.failed { color: #a01010; }
.legend { display: flex; flex-wrap: wrap; gap: 4px 14px; font-size: 0.85em; margin: 4px 0 8px; }
.swatch { display: inline-block; width: 14px; height: 14px; border: 1px solid #888; vertical-align: middle;
          margin-right: 4px; }
img.plain { max-width: 100%; height: auto; image-rendering: pixelated; }
"""


def printable(text: str) -> str:
    """``text`` with the bytes of a file name that is not valid UTF-8 (Python's surrogate escapes) shown as
    U+FFFD, so that the page can be written as UTF-8."""
    return text.encode("utf-8", "surrogateescape").decode("utf-8", "replace")


def esc(value: Any) -> str:
    """HTML-escaped, printable text of ``value``."""
    return html.escape(printable(str(value)), quote=True)


def href(name: str | os.PathLike) -> str:
    """A relative link to the file or folder ``name`` (percent-encoded from its bytes, so names that are
    not valid UTF-8 still link to the right file)."""
    return quote(os.fsencode(name))


def display_size(rgb: np.ndarray, max_side: int = DISPLAY_MAX_SIDE) -> np.ndarray:
    """``rgb`` downscaled (area interpolation) so that its longer side is at most ``max_side``."""
    h, w = rgb.shape[:2]
    scale = max_side / max(h, w)
    if scale >= 1:
        return rgb
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)


def png_data_uri(rgb: np.ndarray) -> str:
    """``data:image/png;base64,...`` of an H x W x 3 (RGB) or H x W uint8 image."""
    arr = np.ascontiguousarray(rgb)
    if arr.ndim == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", arr)
    if not ok:
        raise ValueError(f"could not encode a {arr.shape} image as PNG")
    return "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def fmt_number(value: Any, digits: int = 3) -> str:
    """A number for a table (``-`` for None/NaN, integers without decimals), anything else as text."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        if not math.isfinite(value):
            return "-"
        if abs(value) >= 10 ** digits:
            return f"{value:,.0f}"
        return f"{value:.{digits}f}".rstrip("0").rstrip(".")
    return str(value)


class Markup(str):
    """A string that is already HTML (not escaped again by :func:`table`)."""


def table(headers: Sequence[str], rows: Iterable[Sequence[Any]], text_columns: int = 1) -> str:
    """An HTML table; the first ``text_columns`` columns are left-aligned text, the rest numbers.

    Cells that are already HTML (``Markup``) are inserted as they are; others are escaped.
    """
    def cell(tag: str, i: int, value: Any) -> str:
        cls = ' class="text"' if i < text_columns else ""
        content = str(value) if isinstance(value, Markup) else esc(fmt_number(value))
        return f"<{tag}{cls}>{content}</{tag}>"

    head = "".join(cell("th", i, h) for i, h in enumerate(headers))
    body = "".join("<tr>" + "".join(cell("td", i, v) for i, v in enumerate(r)) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def legend(items: Iterable[tuple[tuple[int, int, int], str]]) -> str:
    """A row of colour swatches with labels (for categorical images: agreement, error bins, masks)."""
    spans = "".join(
        f'<span><span class="swatch" style="background: rgb({r},{g},{b})"></span>{esc(label)}</span>'
        for (r, g, b), label in items
    )
    return f'<div class="legend">{spans}</div>'


class Page:
    """An HTML page built section by section; plotly.js is embedded once when a figure is added.

    >>> page = Page("teddy", "stereopipe report")
    >>> page.section("summary", "Summary", "<p>hello</p>")
    >>> text = page.render()
    """

    def __init__(self, title: str, subtitle: str = "") -> None:
        self.title = title
        self.subtitle = subtitle
        self.sections: list[tuple[str, str, str]] = []
        self.uses_plotly = False

    def section(self, anchor: str, heading: str, body: str) -> None:
        """Append a section (``anchor`` is its id, for the navigation bar)."""
        self.sections.append((anchor, heading, body))

    def figure(self, fig: Any, div_id: str, height: int = 420, caption: str = "", extra: str = "") -> str:
        """HTML of a plotly figure (a ``go.Figure`` or a figure dict; without plotly.js: the page embeds that
        once), with an optional caption and ``extra`` HTML (a legend) below it."""
        import plotly.io as pio

        self.uses_plotly = True
        div = pio.to_html(
            fig, include_plotlyjs=False, full_html=False, config=PLOTLY_CONFIG, div_id=div_id,
            default_width="100%", default_height=f"{int(height)}px", validate=False,
        )
        cap = f'<p class="caption">{esc(caption)}</p>' if caption else ""
        return f'<div class="figure">{div}{cap}{extra}</div>'

    def render(self) -> str:
        """The whole document as text."""
        head = [
            "<!DOCTYPE html>",
            '<html lang="en"><head><meta charset="utf-8">',
            '<meta name="viewport" content="width=device-width, initial-scale=1">',
            f"<title>{esc(self.title)}</title>",
            f"<style>{STYLE}</style>",
        ]
        if self.uses_plotly:
            from plotly.offline import get_plotlyjs

            head.append(f'<script type="text/javascript">{get_plotlyjs()}</script>')
        head.append("</head><body>")
        sub = f"<p>{esc(self.subtitle)}</p>" if self.subtitle else ""
        nav = "".join(f'<a href="#{esc(a)}">{esc(h)}</a>' for a, h, _ in self.sections)
        body = "".join(f'<section id="{esc(a)}"><h2>{esc(h)}</h2>{b}</section>' for a, h, b in self.sections)
        return "\n".join([*head, f"<header><h1>{esc(self.title)}</h1>{sub}</header>", f"<nav>{nav}</nav>",
                          f"<main>{body}</main>", "</body></html>\n"])

    def write(self, path: str | os.PathLike) -> None:
        """Write the page atomically (UTF-8)."""
        with atomic_path(path) as tmp:
            tmp.write_text(printable(self.render()), encoding="utf-8")
