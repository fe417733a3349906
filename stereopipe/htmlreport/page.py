"""An HTML page: sections, tables, embedded images and plotly figures.

Everything the page needs is inside the file or beside it: images are ``data:`` URIs (JPEG for
photographs, PNG for maps whose colours must stay exact), the style is inline and plotly.js (when a
figure is added) is embedded once in ``<head>``, or, for the pages of a sequence, loaded from one local
copy by a relative URL (:func:`write_plotly_js`); nothing is fetched from the network, so the page works
offline.

The plotly Python package is not imported: a figure is a plain ``{"data": [...], "layout": {...}}`` dict
(what plotly.js takes), serialised with :func:`json.dumps` and drawn by one ``Plotly.newPlot`` call; the
plotly.js bundle and plotly's default template are read from the installed package's data folder.
"""

from __future__ import annotations

import base64
import functools
import html
import importlib.util
import json
import math
import os
import secrets
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import quote

import cv2
import numpy as np

from stereopipe.export.atomic import atomic_path

#: Longest side, in pixels, of an image embedded in a report (larger ones are downscaled for display).
DISPLAY_MAX_SIDE = 1280

#: Plotly's per-figure options: no logo, resizing with the window.
PLOTLY_CONFIG = {"displaylogo": False, "responsive": True}

#: File name of the shared plotly.js of a sequence (:func:`write_plotly_js`).
PLOTLY_JS_NAME = "plotly.min.js"

#: JPEG quality of embedded photographs; PNG compression level of embedded maps (1: fast, a little larger).
JPEG_QUALITY = 90
PNG_COMPRESSION = 1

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


def display_size(rgb: np.ndarray, max_side: int = DISPLAY_MAX_SIDE, exact: bool = False) -> np.ndarray:
    """``rgb`` downscaled so that its longer side is at most ``max_side``: area interpolation, or nearest
    neighbour with ``exact`` (an overlay whose colours and transparency must stay as they are)."""
    h, w = rgb.shape[:2]
    scale = max_side / max(h, w)
    if scale >= 1:
        return rgb
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return cv2.resize(rgb, size, interpolation=cv2.INTER_NEAREST if exact else cv2.INTER_AREA)


def _encode(rgb: np.ndarray, ext: str, params: list[int]) -> bytes:
    arr = np.ascontiguousarray(rgb)
    if arr.ndim == 3 and arr.shape[2] == 4:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGBA2BGRA)
    elif arr.ndim == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(ext, arr, params)
    if not ok:
        raise ValueError(f"could not encode a {arr.shape} image as {ext[1:].upper()}")
    return buf.tobytes()


def png_data_uri(rgb: np.ndarray, level: int = PNG_COMPRESSION) -> str:
    """``data:image/png;base64,...`` of an H x W x 3 (RGB), H x W x 4 (RGBA) or H x W uint8 image (lossless:
    for maps whose colours mean something).

    No PNG row filter: on colour-mapped and categorical images the prediction filters gain nothing (the
    files come out no larger) and choosing them takes most of the encoding time."""
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(level)]
    if hasattr(cv2, "IMWRITE_PNG_FILTER"):  # OpenCV >= 4.11
        params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
    data = _encode(rgb, ".png", params)
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def jpeg_data_uri(rgb: np.ndarray, quality: int = JPEG_QUALITY) -> str:
    """``data:image/jpeg;base64,...`` of an H x W x 3 (RGB) or H x W uint8 image (for photographs).

    Colour is not subsampled (4:4:4), so thin coloured lines drawn on a photograph (the epipolar lines)
    keep their colour."""
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    if hasattr(cv2, "IMWRITE_JPEG_SAMPLING_FACTOR"):  # OpenCV >= 4.5.5
        params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]
    data = _encode(rgb, ".jpg", params)
    return "data:image/jpeg;base64," + base64.b64encode(data).decode("ascii")


def _plotly_package_data() -> Path:
    """The installed plotly package's ``package_data`` folder, found without importing plotly."""
    spec = importlib.util.find_spec("plotly")
    locations = list(spec.submodule_search_locations or []) if spec is not None else []
    for loc in locations:
        folder = Path(loc) / "package_data"
        if (folder / "plotly.min.js").is_file():
            return folder
    raise RuntimeError("plotly is not installed (its package_data/plotly.min.js was not found): "
                       "pip install plotly")


@functools.cache
def plotly_js() -> bytes:
    """The plotly.js bundle that the installed plotly package ships (read once per process)."""
    return (_plotly_package_data() / "plotly.min.js").read_bytes()


def write_plotly_js(folder: str | os.PathLike) -> Path:
    """Write plotly.js as ``folder/plotly.min.js`` (atomically), for pages that load it by a relative URL
    (``Page(..., plotly_js="../plotly.min.js")``); returns its path."""
    path = Path(folder) / PLOTLY_JS_NAME
    with atomic_path(path) as tmp:
        tmp.write_bytes(plotly_js())
    return path


@functools.cache
def _default_template() -> dict[str, Any]:
    """plotly's default template ("plotly", what ``go.Figure`` applies), read from the package's data
    folder; empty (plotly.js's own defaults) if the file is missing."""
    try:
        return json.loads((_plotly_package_data() / "templates" / "plotly.json").read_text(encoding="utf-8"))
    except (OSError, RuntimeError, ValueError):
        return {}


def template(trace_types: Iterable[str]) -> dict[str, Any]:
    """plotly's default template with its layout and the trace defaults of ``trace_types`` only (the rest
    would only make the page larger)."""
    tpl = _default_template()
    data = tpl.get("data") or {}
    out: dict[str, Any] = {"data": {t: data[t] for t in dict.fromkeys(trace_types) if t in data}}
    if "layout" in tpl:
        out["layout"] = tpl["layout"]
    return out


def plotly_figure(data: list[dict[str, Any]], layout: dict[str, Any], styled: bool = True) -> dict[str, Any]:
    """A figure dict as plotly.js takes it; with ``styled`` plotly's default template is set in the layout
    (the look a ``go.Figure`` has)."""
    if styled:
        layout = {**layout, "template": template(str(trace.get("type", "scatter")) for trace in data)}
    return {"data": data, "layout": layout}


class JSONText:
    """Text that is already JSON (a long array written in one vectorised pass), put into a figure's
    JSON as it is by :func:`script_json`. It must be ASCII and hold no ``<``."""

    __slots__ = ("text",)

    def __init__(self, text: str) -> None:
        if not text.isascii() or "<" in text:
            raise ValueError("JSONText must be ASCII without '<'")
        self.text = text


def script_json(value: Any) -> str:
    """Compact JSON of ``value`` (numpy arrays as lists, :class:`JSONText` as it is) that is safe inside
    ``<script>``: ASCII only, and ``<`` escaped so no text can close the script."""
    fragments: list[str] = []
    token = secrets.token_hex(8)  # placeholders no string of the figure can equal by chance

    def default(obj: Any) -> Any:
        if isinstance(obj, JSONText):
            fragments.append(obj.text)
            return f"\x00{token}-{len(fragments) - 1}\x00"  # a placeholder string, replaced below
        if isinstance(obj, np.ndarray):
            return obj.tolist()
        if isinstance(obj, np.generic):
            return obj.item()
        raise TypeError(f"{type(obj).__name__} is not JSON serialisable")

    text = json.dumps(value, separators=(",", ":"), default=default).replace("<", "\\u003c")
    for i, fragment in enumerate(fragments):
        text = text.replace(f'"\\u0000{token}-{i}\\u0000"', fragment, 1)
    return text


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
    """An HTML page built section by section; plotly.js is embedded once when a figure is added, or
    loaded from ``plotly_js``, a relative URL of a local copy, when given.

    >>> page = Page("teddy", "stereopipe report")
    >>> page.section("summary", "Summary", "<p>hello</p>")
    >>> text = page.render()
    """

    def __init__(self, title: str, subtitle: str = "", plotly_js: str | None = None) -> None:
        self.title = title
        self.subtitle = subtitle
        self.plotly_js = plotly_js
        self.sections: list[tuple[str, str, str]] = []
        self.uses_plotly = False

    def section(self, anchor: str, heading: str, body: str) -> None:
        """Append a section (``anchor`` is its id, for the navigation bar)."""
        self.sections.append((anchor, heading, body))

    def figure(self, fig: Mapping[str, Any], div_id: str, height: int = 420, caption: str = "",
               extra: str = "") -> str:
        """HTML of a plotly figure (a ``{"data": [...], "layout": {...}}`` dict, drawn by one
        ``Plotly.newPlot`` call; the page provides plotly.js), with an optional caption and ``extra`` HTML
        (a legend) below it."""
        self.uses_plotly = True
        fid = esc(div_id)
        args = ",".join([script_json(str(div_id)), script_json(list(fig.get("data", []))),
                         script_json(dict(fig.get("layout", {}))), script_json(PLOTLY_CONFIG)])
        div = (f'<div id="{fid}" class="plotly-graph-div" style="height:{int(height)}px; width:100%;"></div>'
               f"<script>Plotly.newPlot({args});</script>")
        cap = f'<p class="caption">{esc(caption)}</p>' if caption else ""
        return f'<div class="figure">{div}{cap}{extra}</div>'

    def _parts(self) -> tuple[str, bytes, str]:
        """The document as the text before plotly.js, plotly.js itself (empty when not embedded) and the
        text after it."""
        head = [
            "<!DOCTYPE html>",
            '<html lang="en"><head><meta charset="utf-8">',
            '<meta name="viewport" content="width=device-width, initial-scale=1">',
            f"<title>{esc(self.title)}</title>",
            f"<style>{STYLE}</style>",
        ]
        embedded = b""
        if self.uses_plotly and self.plotly_js is not None:
            head.append(f'<script src="{esc(self.plotly_js)}"></script>')
        elif self.uses_plotly:
            head.append('<script type="text/javascript">')
            embedded = plotly_js()
        sub = f"<p>{esc(self.subtitle)}</p>" if self.subtitle else ""
        nav = "".join(f'<a href="#{esc(a)}">{esc(h)}</a>' for a, h, _ in self.sections)
        body = "".join(f'<section id="{esc(a)}"><h2>{esc(h)}</h2>{b}</section>' for a, h, b in self.sections)
        tail = "\n".join([*(["</script>"] if embedded else []), "</head><body>",
                          f"<header><h1>{esc(self.title)}</h1>{sub}</header>", f"<nav>{nav}</nav>",
                          f"<main>{body}</main>", "</body></html>\n"])
        return "\n".join(head) + ("" if embedded else "\n"), embedded, tail

    def render(self) -> str:
        """The whole document as text."""
        before, embedded, after = self._parts()
        return before + embedded.decode("utf-8") + after

    def write(self, path: str | os.PathLike) -> None:
        """Write the page atomically (UTF-8; plotly.js copied as the bytes it is shipped as)."""
        before, embedded, after = self._parts()
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            fh.write(printable(before).encode("utf-8"))
            fh.write(embedded)
            fh.write(printable(after).encode("utf-8"))
