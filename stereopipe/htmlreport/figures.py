"""Plotly figures of a report: images with colour bars, histograms, timings and the 3-D point cloud.

Each builder returns a plain figure dict (``{"data": [...], "layout": {...}}``, what plotly.js takes and
what ``go.Figure(...).to_dict()`` would give) for :meth:`stereopipe.htmlreport.page.Page.figure`: the
plotly Python package is not imported, and numeric arrays go into the page as plotly.js typed arrays
(``{"dtype": "f4", "bdata": base64}``, plotly.js >= 2.28).
"""

from __future__ import annotations

import base64
import functools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from stereopipe.cloud import finite_points
from stereopipe.htmlreport.page import JSONText, display_size, jpeg_data_uri, plotly_figure, png_data_uri
from stereopipe.preview import COLORMAPS, colorize

#: Most points shown in the 3-D view (a random subset of the cloud beyond that).
MAX_CLOUD_POINTS = 50_000


@dataclass(frozen=True)
class ColourScale:
    """A continuous colour scale: OpenCV colour map ``colormap`` from ``vmin`` to ``vmax`` in ``unit``."""

    vmin: float
    vmax: float
    unit: str
    colormap: str = "turbo"

    @classmethod
    def of(cls, values: np.ndarray, unit: str, colormap: str = "turbo", lo: float = 1.0, hi: float = 99.0,
           zero: bool = False) -> ColourScale:
        """The ``lo``..``hi`` percentile range of the finite values (from 0 when ``zero``)."""
        v = np.asarray(values)
        v = v[np.isfinite(v)]
        if v.size == 0:
            return cls(0.0, 1.0, unit, colormap)
        if zero:
            vmin, vmax = 0.0, float(np.percentile(v, hi))
        else:
            vmin, vmax = (float(x) for x in np.percentile(v, [lo, hi]))
        return cls(vmin, vmax if vmax > vmin else vmin + 1e-6, unit, colormap)

    def colorize(self, values: np.ndarray) -> np.ndarray:
        """H x W x 3 uint8 RGB of ``values`` on this scale (NaN black): the same colours as
        :func:`stereopipe.preview.colorize` (the same rounding to one of the map's 256 entries), looked up
        in one table instead of masked copies."""
        v = np.asarray(values, dtype=np.float32)
        if v.ndim != 2:
            return colorize(values, self.vmin, self.vmax, self.colormap)
        lo = np.float32(self.vmin)
        hi = self.vmax if self.vmax > self.vmin else self.vmin + 1e-6
        finite = np.isfinite(v)
        scaled = np.where(finite, v, lo)  # preview.colorize's arithmetic, in place
        scaled -= lo
        scaled /= np.float32(hi - lo)
        np.clip(scaled, 0.0, 1.0, out=scaled)
        scaled *= 255
        np.rint(scaled, out=scaled)
        index = scaled.astype(np.uint16)
        index[~finite] = 256
        return np.take(_colour_table(self.colormap), index, axis=0)

    def plotly_scale(self, steps: int = 17) -> list[list[Any]]:
        """The same colour map as plotly's ``[[position, "rgb(r,g,b)"], ...]`` (sampled from OpenCV's)."""
        ramp = np.linspace(0, 255, steps).round().astype(np.uint8).reshape(-1, 1)
        bgr = cv2.applyColorMap(ramp, COLORMAPS[self.colormap]).reshape(-1, 3)
        return [[i / (steps - 1), f"rgb({c[2]},{c[1]},{c[0]})"] for i, c in enumerate(bgr)]


@functools.cache
def _colour_table(colormap: str) -> np.ndarray:
    """257 x 3 uint8 RGB: OpenCV's ``colormap`` at indices 0..255, black (no value) at 256."""
    ramp = np.arange(256, dtype=np.uint8).reshape(-1, 1)
    rgb = cv2.applyColorMap(ramp, COLORMAPS[colormap]).reshape(-1, 3)[:, ::-1]
    table = np.vstack([rgb, np.zeros((1, 3), np.uint8)])
    table.setflags(write=False)
    return table


def image_figure(rgb: np.ndarray, title: str, scale: ColourScale | None = None, photo: bool = False,
                 overlay: np.ndarray | None = None) -> dict[str, Any]:
    """An image (embedded, downscaled for display: JPEG when ``photo``, else PNG so that a map's colours
    stay exact) on axes in the original pixels, with ``scale``'s colour bar beside it when given, and an
    H x W x 4 RGBA ``overlay`` (PNG, exact colours, transparent where alpha is 0) drawn over it."""
    h, w = rgb.shape[:2]
    shown = display_size(rgb)
    step = w / shown.shape[1]
    source = jpeg_data_uri(shown) if photo else png_data_uri(shown)
    data: list[dict[str, Any]] = [{"type": "image", "source": source, "dx": step, "dy": step, "x0": step / 2,
                                   "y0": step / 2, "hoverinfo": "x+y", "name": title}]
    if overlay is not None:
        over = display_size(overlay, exact=True)
        ostep = w / over.shape[1]
        data.append({"type": "image", "source": png_data_uri(over), "dx": ostep, "dy": ostep, "x0": ostep / 2,
                     "y0": ostep / 2, "hoverinfo": "skip", "name": f"{title} (overlay)"})
    if scale is not None:  # an invisible marker carries the colour bar
        data.append({
            "type": "scatter", "x": [None], "y": [None], "mode": "markers", "hoverinfo": "skip",
            "showlegend": False,
            "marker": {"color": [scale.vmin, scale.vmax], "cmin": scale.vmin, "cmax": scale.vmax,
                       "colorscale": scale.plotly_scale(), "showscale": True,
                       "colorbar": {"thickness": 14, "title": {"text": scale.unit}}},
        })
    layout = {
        "title": {"text": title, "font": {"size": 14}}, "margin": {"l": 40, "r": 10, "t": 36, "b": 30},
        "plot_bgcolor": "#fff",
        "xaxis": {"range": [0, w], "showgrid": False, "zeroline": False, "constrain": "domain"},
        "yaxis": {"range": [h, 0], "showgrid": False, "zeroline": False, "scaleanchor": "x", "constrain": "domain"},
    }
    return plotly_figure(data, layout)


def figure_height(width_px: int, height_px: int, shown_width: int = 600, extra: int = 70) -> int:
    """Height in CSS pixels for an image figure about ``shown_width`` wide."""
    return int(min(900, max(220, shown_width * height_px / max(width_px, 1) + extra)))


def histogram_figure(values: np.ndarray, title: str, unit: str, bins: int = 80) -> dict[str, Any]:
    """A bar chart of the finite values' histogram (0.1 to 99.9 percentile range), counts precomputed so
    the page holds ``bins`` numbers, not every pixel."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    data: list[dict[str, Any]] = []
    with np.errstate(over="ignore", invalid="ignore"):
        lo, hi = np.percentile(v, [0.1, 99.9]) if v.size else (0.0, 0.0)
        hi = max(hi, lo + max(abs(lo) * 1e-6, 1e-6))  # a constant map still gets one visible bar
        drawable = bool(v.size) and bool(np.isfinite(hi - lo))  # near the float64 limit: no bars, no error
    if drawable:
        counts, edges = np.histogram(v, bins=bins, range=(lo, hi))
        centres = (edges[:-1] + edges[1:]) / 2
        data.append({"type": "bar", "x": typed_array(centres, "f8"), "y": typed_array(counts, "i4"),
                     "width": typed_array(np.diff(edges), "f8"), "marker": {"color": "#3b6ea8"},
                     "hovertemplate": f"%{{x:.3g}} {unit}: %{{y}} px<extra></extra>"})
    layout = {"title": {"text": title, "font": {"size": 14}}, "bargap": 0,
              "margin": {"l": 50, "r": 10, "t": 36, "b": 40},
              "xaxis": {"title": {"text": unit}}, "yaxis": {"title": {"text": "pixels"}}}
    return plotly_figure(data, layout)


def timings_figure(timings: Mapping[str, float]) -> dict[str, Any]:
    """Horizontal bars of seconds per stage, in pipeline order from the top."""
    names = list(timings)[::-1]
    secs = [float(timings[n]) for n in names]
    data = [{"type": "bar", "x": secs, "y": names, "orientation": "h", "marker": {"color": "#5a8f3c"},
             "text": [f"{s:.3f} s" for s in secs], "textposition": "auto",
             "hovertemplate": "%{y}: %{x:.3f} s<extra></extra>"}]
    layout = {"title": {"text": f"per-stage time (total {sum(secs):.2f} s)", "font": {"size": 14}},
              "margin": {"l": 90, "r": 10, "t": 36, "b": 40}, "xaxis": {"title": {"text": "seconds"}}}
    return plotly_figure(data, layout)


def subsample_cloud(points: np.ndarray, colours: np.ndarray | None, max_points: int = MAX_CLOUD_POINTS,
                    seed: int = 0) -> tuple[np.ndarray, np.ndarray | None]:
    """Finite points (N x 3) and their colours, at most ``max_points`` of them (a seeded random subset)."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    cols = None if colours is None else np.asarray(colours).reshape(-1, 3)
    keep = finite_points(pts)
    if not keep.all():
        pts = pts[keep]
        cols = None if cols is None else cols[keep]
    if len(pts) > max_points:
        idx = np.sort(np.random.default_rng(seed).choice(len(pts), max_points, replace=False))
        pts = pts.take(idx, axis=0)
        cols = None if cols is None else cols.take(idx, axis=0)
    return pts, cols


#: The typed-array dtypes of plotly.js used here, as numpy (little-endian) dtypes.
TYPED_DTYPES = {"f4": "<f4", "f8": "<f8", "i4": "<i4", "u1": "u1"}


def typed_array(values: np.ndarray, dtype: str = "f4") -> dict[str, str]:
    """plotly.js's typed-array form of a 1-D array (``{"dtype": "f4", "bdata": base64}``): a few bytes a
    value in the page instead of a decimal number."""
    data = np.ascontiguousarray(values, dtype=TYPED_DTYPES[dtype])
    return {"dtype": dtype, "bdata": base64.b64encode(data.tobytes()).decode("ascii")}


_HEX_DIGITS = np.frombuffer(b"0123456789abcdef", dtype=np.uint8)


def hex_colours_json(colours: np.ndarray) -> str:
    """The JSON array of ``"#rrggbb"`` strings of N x 3 uint8 RGB colours, written in one vectorised pass
    (10 bytes a point) rather than formatted and serialised one string at a time."""
    rgb = np.asarray(colours, dtype=np.uint8).reshape(-1, 3)
    if not len(rgb):
        return "[]"
    chars = np.empty((len(rgb), 10), dtype=np.uint8)
    chars[:, 0] = chars[:, 8] = ord('"')
    chars[:, 1] = ord("#")
    chars[:, 2:8:2] = _HEX_DIGITS[rgb >> 4]
    chars[:, 3:8:2] = _HEX_DIGITS[rgb & 15]
    chars[:, 9] = ord(",")
    return "[" + chars.tobytes()[:-1].decode("ascii") + "]"


def cloud_figure(points: np.ndarray, colours: np.ndarray | None, title: str) -> dict[str, Any]:
    """An interactive 3-D scatter of N x 3 points in metres (camera frame: x right, y down, z forward),
    coloured by N x 3 uint8 RGB ``colours`` (by depth without), viewed from behind the camera.

    Colours must already be uint8 (:func:`stereopipe.cloud.colors_to_uint8`): they are not rescaled here.
    Positions are float32 typed arrays; plotly.js's default look (no template), as before.
    """
    pts = np.asarray(points, dtype=np.float32)
    marker: dict[str, Any] = {"size": 1.6}
    if colours is not None:
        cols = np.asarray(colours)
        if cols.dtype != np.uint8:
            raise TypeError(f"cloud colours must be uint8 RGB, not {cols.dtype}")
        marker["color"] = JSONText(hex_colours_json(cols))
    else:
        marker.update(color=typed_array(pts[:, 2]), colorscale="Viridis", showscale=True,
                      colorbar={"title": {"text": "z (m)"}})
    trace = {
        "type": "scatter3d", "mode": "markers", "name": "cloud", "marker": marker,
        "x": typed_array(pts[:, 0]), "y": typed_array(pts[:, 1]), "z": typed_array(pts[:, 2]),
        "hovertemplate": "x %{x:.3f} m<br>y %{y:.3f} m<br>z %{z:.3f} m<extra></extra>",
    }
    layout = {
        "title": {"text": title, "font": {"size": 14}}, "margin": {"l": 0, "r": 0, "t": 36, "b": 0},
        "showlegend": False,
        "scene": {"aspectmode": "data", "xaxis": {"title": {"text": "x (m)"}},
                  "yaxis": {"title": {"text": "y (m)"}}, "zaxis": {"title": {"text": "z (m)"}},
                  "camera": {"up": {"x": 0, "y": -1, "z": 0}, "eye": {"x": 0.15, "y": -0.35, "z": -1.7}}},
    }
    return plotly_figure([trace], layout, styled=False)
