"""Plotly figures of a report: images with colour bars, histograms, timings and the 3-D point cloud.

plotly is imported inside each builder, so importing this module (and ``stereopipe --help``) does not
load it.
"""

from __future__ import annotations

import base64
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from stereopipe.htmlreport.page import display_size, png_data_uri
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
        vmin = 0.0 if zero else float(np.percentile(v, lo))
        vmax = float(np.percentile(v, hi))
        return cls(vmin, vmax if vmax > vmin else vmin + 1e-6, unit, colormap)

    def colorize(self, values: np.ndarray) -> np.ndarray:
        """H x W x 3 uint8 RGB of ``values`` on this scale (NaN black), by :func:`stereopipe.preview.colorize`."""
        return colorize(values, self.vmin, self.vmax, self.colormap)

    def plotly_scale(self, steps: int = 17) -> list[list[Any]]:
        """The same colour map as plotly's ``[[position, "rgb(r,g,b)"], ...]`` (sampled from OpenCV's)."""
        ramp = np.linspace(0, 255, steps).round().astype(np.uint8).reshape(-1, 1)
        bgr = cv2.applyColorMap(ramp, COLORMAPS[self.colormap]).reshape(-1, 3)
        return [[i / (steps - 1), f"rgb({c[2]},{c[1]},{c[0]})"] for i, c in enumerate(bgr)]


def image_figure(rgb: np.ndarray, title: str, scale: ColourScale | None = None) -> Any:
    """An image (embedded PNG, downscaled for display) on axes in the original pixels, with ``scale``'s
    colour bar beside it when given."""
    import plotly.graph_objects as go

    h, w = rgb.shape[:2]
    shown = display_size(rgb)
    step = w / shown.shape[1]
    fig = go.Figure(go.Image(source=png_data_uri(shown), dx=step, dy=step, x0=step / 2, y0=step / 2,
                             hoverinfo="x+y", name=title))
    if scale is not None:  # an invisible marker carries the colour bar
        fig.add_trace(go.Scatter(
            x=[None], y=[None], mode="markers", hoverinfo="skip", showlegend=False,
            marker=dict(color=[scale.vmin, scale.vmax], cmin=scale.vmin, cmax=scale.vmax,
                        colorscale=scale.plotly_scale(), showscale=True,
                        colorbar=dict(title=dict(text=scale.unit), thickness=14)),
        ))
    fig.update_layout(title=dict(text=title, font=dict(size=14)), margin=dict(l=40, r=10, t=36, b=30),
                      plot_bgcolor="#fff")
    fig.update_xaxes(range=[0, w], showgrid=False, zeroline=False, constrain="domain")
    fig.update_yaxes(range=[h, 0], showgrid=False, zeroline=False, scaleanchor="x", constrain="domain")
    return fig


def figure_height(width_px: int, height_px: int, shown_width: int = 600, extra: int = 70) -> int:
    """Height in CSS pixels for an image figure about ``shown_width`` wide."""
    return int(min(900, max(220, shown_width * height_px / max(width_px, 1) + extra)))


def histogram_figure(values: np.ndarray, title: str, unit: str, bins: int = 80) -> Any:
    """A bar chart of the finite values' histogram (0.1 to 99.9 percentile range), counts precomputed so
    the page holds ``bins`` numbers, not every pixel."""
    import plotly.graph_objects as go

    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    fig = go.Figure()
    if v.size:
        lo, hi = np.percentile(v, [0.1, 99.9])
        hi = hi if hi > lo else lo + 1e-6
        counts, edges = np.histogram(v, bins=bins, range=(lo, hi))
        centres = (edges[:-1] + edges[1:]) / 2
        fig.add_trace(go.Bar(x=centres, y=counts, width=np.diff(edges), marker_color="#3b6ea8",
                             hovertemplate=f"%{{x:.3g}} {unit}: %{{y}} px<extra></extra>"))
    fig.update_layout(title=dict(text=title, font=dict(size=14)), bargap=0, margin=dict(l=50, r=10, t=36, b=40),
                      xaxis_title=unit, yaxis_title="pixels")
    return fig


def timings_figure(timings: Mapping[str, float]) -> Any:
    """Horizontal bars of seconds per stage, in pipeline order from the top."""
    import plotly.graph_objects as go

    names = list(timings)[::-1]
    secs = [float(timings[n]) for n in names]
    fig = go.Figure(go.Bar(x=secs, y=names, orientation="h", marker_color="#5a8f3c",
                           text=[f"{s:.3f} s" for s in secs], textposition="auto",
                           hovertemplate="%{y}: %{x:.3f} s<extra></extra>"))
    fig.update_layout(title=dict(text=f"per-stage time (total {sum(secs):.2f} s)", font=dict(size=14)),
                      margin=dict(l=90, r=10, t=36, b=40), xaxis_title="seconds")
    return fig


def subsample_cloud(points: np.ndarray, colours: np.ndarray | None, max_points: int = MAX_CLOUD_POINTS,
                    seed: int = 0) -> tuple[np.ndarray, np.ndarray | None]:
    """Finite points (N x 3) and their colours, at most ``max_points`` of them (a seeded random subset)."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    cols = None if colours is None else np.asarray(colours).reshape(-1, 3)
    keep = np.isfinite(pts).all(axis=1)
    pts = pts[keep]
    cols = None if cols is None else cols[keep]
    if len(pts) > max_points:
        idx = np.sort(np.random.default_rng(seed).choice(len(pts), max_points, replace=False))
        pts = pts[idx]
        cols = None if cols is None else cols[idx]
    return pts, cols


def typed_array(values: np.ndarray) -> dict[str, str]:
    """plotly.js's typed-array form of a 1-D float array (``{"dtype": "f4", "bdata": base64}``): 4 bytes
    a value in the page instead of a decimal number."""
    data = np.ascontiguousarray(values, dtype="<f4")
    return {"dtype": "f4", "bdata": base64.b64encode(data.tobytes()).decode("ascii")}


def cloud_figure(points: np.ndarray, colours: np.ndarray | None, title: str) -> dict[str, Any]:
    """An interactive 3-D scatter of N x 3 points in metres (camera frame: x right, y down, z forward),
    coloured by N x 3 uint8 RGB ``colours`` (by depth without), viewed from behind the camera.

    A plain figure dict: plotly's per-element validation of tens of thousands of colours would take seconds.
    """
    pts = np.asarray(points, dtype=np.float32)
    marker: dict[str, Any] = {"size": 1.6}
    if colours is not None:
        marker["color"] = [f"#{r:02x}{g:02x}{b:02x}" for r, g, b in np.asarray(colours, dtype=np.uint8).tolist()]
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
    return {"data": [trace], "layout": layout}
