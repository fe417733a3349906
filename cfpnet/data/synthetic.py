"""Procedural stereo scenes with exact ground truth, for training without downloads.

A scene is a stack of planar layers in the left camera's coordinates: a background plane covering the
image and 3-9 shapes (ellipses, star-shaped polygons, quads), each on its own slanted plane
``d(x, y) = a·x + b·y + c`` (disparity in pixels) and carrying its own texture (a crop of a photograph
that ships with scikit-image, or multi-octave value noise). Rendering is exact:

- left view: at each pixel, the layer with the largest disparity (nearest) among those covering it
  (a per-pixel z-buffer) gives the colour ``T(x, y)`` and the ground truth ``d(x, y)``;
- right view: for each layer, each right pixel ``x_r`` is mapped back to the layer's own surface by
  solving ``x_l - d(x_l, y) = x_r``, i.e. ``x_l = (x_r + b·y + c) / (1 - a)`` (exact inverse mapping);
  the layer covers that pixel iff its shape contains ``(x_l, y)``, and the z-buffer keeps the nearest;
  the colour is the layer's texture at ``(x_l, y)`` (bilinear);
- non-occlusion: a left pixel is visible in the right view iff ``x - d`` is inside the image and no
  other layer is nearer at that right-view position (the same analytic test).

The ``realistic`` style (:class:`SyntheticConfig`, ``style="realistic"``) keeps that exactness and adds:
textures from the left views of training stereo families (``photo_dirs``), curved layers (a quadric
term on the plane; the right view's inverse mapping ``x_l - d(x_l, y) = x_r`` is then solved per pixel
by Newton's method, unique because ``|dd/dx| <= 0.5`` on the patch), thin structures (poles, wires),
nearly textureless layers, highlights that move differently from their surface between the views
(non-Lambertian, after rendering), road layouts (a far plane, a ground plane reaching the top of the
disparity range at the bottom row, boxes and poles standing on it, wires) and per-view vignetting.
``style="planar"`` (the default) is the original generator, draw for draw.

So warping the right view by the ground truth reproduces the left view on non-occluded pixels up to
bilinear interpolation of the texture (exactly, for integer fronto-parallel disparities). Then each
view gets its own photometric changes (gain per channel, gamma, blur, noise) and, optionally, the
right view a small vertical shift (a rectification error the network should tolerate; the ground
truth is unchanged). Sample ``i`` of seed ``s`` is drawn from ``numpy.random.default_rng([s, i])``,
so it is identical whatever the order or worker.

The Motorcycle photograph of ``skimage.data.stereo_motorcycle`` is not used (it is an evaluation scene).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

#: scikit-image sample photographs used as textures (bundled with the package, no download).
PHOTO_NAMES = (
    "astronaut",
    "brick",
    "camera",
    "chelsea",
    "coffee",
    "coins",
    "grass",
    "gravel",
    "hubble_deep_field",
    "immunohistochemistry",
    "moon",
    "page",
    "retina",
    "rocket",
    "text",
    "clock",
    "cell",
)


def _fit_1024(img: np.ndarray) -> np.ndarray:
    import cv2

    s = 1024 / max(img.shape[:2])
    if s < 1:
        img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img)


@functools.lru_cache(maxsize=4)
def photo_bank(dirs: tuple[str, ...] = ()) -> tuple[np.ndarray, ...]:
    """The texture photographs as ``H x W x 3`` float32 in [0, 1] (loaded once per process, <= 1024 px):
    scikit-image's sample photographs, then the ``*/view1.png`` left views under each of ``dirs``
    (sorted; a missing folder adds nothing)."""
    from pathlib import Path

    import cv2

    out = list(_skimage_bank())
    for d in dirs:
        for f in sorted(Path(d).glob("*/view1.png")) if Path(d).is_dir() else []:
            img = cv2.imdecode(np.fromfile(str(f), dtype=np.uint8), cv2.IMREAD_COLOR)  # bytes read in Python
            if img is not None:
                out.append(_fit_1024(img[:, :, ::-1].astype(np.float32) / 255.0))
    return tuple(out)


@functools.lru_cache(maxsize=1)
def _skimage_bank() -> tuple[np.ndarray, ...]:
    from skimage import data

    out = []
    for name in PHOTO_NAMES:
        try:
            img = np.asarray(getattr(data, name)())
        except Exception:  # noqa: BLE001 - a photograph missing from this scikit-image is skipped
            continue
        if img.dtype == bool:
            img = img.astype(np.uint8) * 255
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        out.append(_fit_1024(img[:, :, :3].astype(np.float32) / 255.0))
    if not out:
        raise RuntimeError("no scikit-image sample photograph could be loaded for synthetic textures")
    return tuple(out)


#: Per-style values of the optional :class:`SyntheticConfig` fields ("planar" reproduces the original
#: generator exactly: its random draws are unchanged).
STYLES: dict[str, dict[str, Any]] = {
    "planar": {"photo_dirs": (), "curved_prob": 0.0, "thin_prob": 0.0, "textureless_prob": 0.0,
               "specular_prob": 0.0, "road_prob": 0.0, "vignetting": 0.0},
    "realistic": {"photo_dirs": ("../shared/data/middlebury2005_2006",), "curved_prob": 0.35,
                  "thin_prob": 0.15, "textureless_prob": 0.1, "specular_prob": 0.15, "road_prob": 0.3,
                  "vignetting": 0.3},
}


@dataclass
class SyntheticConfig:
    """Parameters of the scene distribution.

    Attributes:
        height, width: image size in pixels.
        max_disparity: every ground-truth disparity lies in ``[min_disparity, max_disparity)``.
        min_disparity: smallest disparity (background planes start near it).
        layers: (min, max) number of shapes in front of the background.
        max_slant: largest plane gradient ``|a|``, ``|b|`` (pixels of disparity per pixel).
        photo_texture_prob: chance a layer is textured with a photograph (else value noise).
        integer_fronto: only integer, fronto-parallel disparities (``a = b = 0``), for exactness tests.
        photometric: apply per-view gain, gamma, blur and noise.
        gain, gamma: ranges of the per-view per-channel gain and per-view gamma.
        blur_sigma: max Gaussian blur sigma (px) per view; noise_sigma: max noise std (of [0, 1]).
        vertical_shift_prob, max_vertical_shift: chance and size (px) of a right-view vertical shift.
        style: "planar" (the original generator: planar layers, scikit-image photographs and value
            noise) or "realistic" (defaults for the fields below, see :data:`STYLES`). The fields below
            left at ``None`` take the style's value; set, they override it.
        photo_dirs: folders whose ``*/view1.png`` (left views of a stereo family) join the texture
            photographs. Only training families belong here (never a held-out evaluation family).
        curved_prob: chance a layer's surface is a quadric patch (``d = plane + A q(u, v)``) instead of a plane.
        thin_prob: chance a shape is a thin structure (a pole or a wire, 1-8 px wide).
        textureless_prob: chance a layer is nearly uniform (faint shading only).
        specular_prob: chance a layer carries a highlight that moves differently from its surface between
            the views (non-Lambertian; the ground truth stays the surface's).
        road_prob: chance the scene is a road layout: a far plane, a ground plane whose disparity grows to
            the bottom row (up to ``max_disparity``), objects and poles standing on it, wires above.
        vignetting: max radial fall-off at the image corners per view (0-1).
    """

    height: int = 256
    width: int = 320
    max_disparity: float = 96.0
    min_disparity: float = 0.5
    layers: tuple[int, int] = (3, 9)
    max_slant: float = 0.15
    photo_texture_prob: float = 0.6
    integer_fronto: bool = False
    photometric: bool = True
    gain: tuple[float, float] = (0.8, 1.2)
    gamma: tuple[float, float] = (0.8, 1.25)
    blur_sigma: float = 1.0
    noise_sigma: float = 0.02
    vertical_shift_prob: float = 0.0
    max_vertical_shift: float = 1.0
    style: str = "planar"
    photo_dirs: tuple[str, ...] | None = None
    curved_prob: float | None = None
    thin_prob: float | None = None
    textureless_prob: float | None = None
    specular_prob: float | None = None
    road_prob: float | None = None
    vignetting: float | None = None

    def __post_init__(self) -> None:
        if self.style not in STYLES:
            raise ValueError(f"SyntheticConfig.style: expected one of {sorted(STYLES)}, got {self.style!r}")
        for name, value in STYLES[self.style].items():  # the style's value for every field left unset
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        self.photo_dirs = tuple(str(d) for d in self.photo_dirs)
        self.layers = tuple(int(v) for v in self.layers)


@dataclass
class Layer:
    """One planar layer: plane ``d = a x + b y + c``, a shape, and a texture whose pixel ``[0, 0]`` lies
    at left-view position ``tex_origin = (x, y)`` and which covers the shape's bounding box."""

    a: float
    b: float
    c: float
    kind: str  # "background", "ellipse", "polygon", "quad"
    params: dict[str, Any] = field(default_factory=dict)
    texture: np.ndarray | None = None
    tex_origin: tuple[int, int] = (0, 0)
    #: quadric term ``(A, qxx, qxy, qyy, x0, y0, R)``: ``A (qxx u^2 + qxy u v + qyy v^2) / R^2`` with
    #: ``u = x - x0``, ``v = y - y0`` (None: a plane)
    quadric: tuple[float, ...] | None = None
    specular: bool = False

    def disparity(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        d = self.a * x + self.b * y + self.c
        if self.quadric is not None:
            amp, qxx, qxy, qyy, x0, y0, r = self.quadric
            u, v = x - x0, y - y0
            d = d + (amp / (r * r)) * (qxx * u * u + qxy * u * v + qyy * v * v)
        return d

    def ddx(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Partial derivative of the disparity along x (< 1 wherever the layer is rendered)."""
        if self.quadric is None:
            return np.full(np.broadcast(x, y).shape, self.a)
        amp, qxx, qxy, _qyy, x0, y0, r = self.quadric
        return self.a + (amp / (r * r)) * (2 * qxx * (x - x0) + qxy * (y - y0))

    def to_left(self, xr: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Left-view x of the surface point seen at right-view ``(xr, y)``: the solution of
        ``x - d(x, y) = xr`` (closed form for a plane; Newton's method, started at the plane's
        solution, for a quadric, where ``1 - dd/dx >= 0.5`` makes it unique and fast: 8 steps reach
        float64 rounding)."""
        x = (xr + self.b * y + self.c) / (1.0 - self.a)
        if self.quadric is None:
            return x
        x = x.astype(np.float64)
        for _ in range(8):
            x = x - (x - self.disparity(x, y) - xr) / np.maximum(1.0 - self.ddx(x, y), 0.05)
        # where the iteration has not met a solution (far outside the patch) no surface point is seen
        return np.where(np.abs(x - self.disparity(x, y) - xr) < 1e-4, x, np.nan)

    def inside(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bool array: points ``(x, y)`` (any float arrays of one shape) inside the shape."""
        if self.kind in ("background", "plane"):
            return np.ones(np.broadcast(x, y).shape, dtype=bool)
        p = self.params
        dx, dy = x - p["cx"], y - p["cy"]
        if self.kind == "ellipse":
            ct, st = math.cos(p["theta"]), math.sin(p["theta"])
            u, v = (dx * ct + dy * st) / p["rx"], (-dx * st + dy * ct) / p["ry"]
            return u * u + v * v <= 1.0
        # star-shaped polygon around its centre: the ray from the centre at the point's angle crosses
        # one edge; the point is inside iff it is on the centre's side of that edge
        dx, dy = np.broadcast_arrays(dx, dy)
        out = np.zeros(dx.shape, dtype=bool)
        near = (np.abs(dx) <= self.radius) & (np.abs(dy) <= self.radius)  # cheap bounding-box prefilter
        px, py = dx[near], dy[near]
        ang, vx, vy = p["angles"], p["vx"], p["vy"]
        phi = np.mod(np.arctan2(py, px) - ang[0], 2 * math.pi) + ang[0]
        k = np.clip(np.searchsorted(ang, phi, side="right") - 1, 0, len(ang) - 1)
        k1 = (k + 1) % len(ang)
        ex, ey = vx[k1] - vx[k], vy[k1] - vy[k]
        cross_p = ex * (py - vy[k]) - ey * (px - vx[k])
        cross_c = ex * (-vy[k]) - ey * (-vx[k])
        out[near] = cross_p * np.sign(cross_c) >= 0
        return out

    @property
    def radius(self) -> float:
        """Radius of a disc around the centre that holds the shape (inf for the background)."""
        p = self.params
        if self.kind in ("background", "plane"):
            return math.inf
        if self.kind == "ellipse":
            return float(max(p["rx"], p["ry"]))
        return float(np.hypot(p["vx"], p["vy"]).max())

    def bounds(self, height: int, width: int) -> tuple[int, int, int, int]:
        """Left-view pixel box ``(x0, x1, y0, y1)`` (end-exclusive, clipped) that holds the shape."""
        if self.kind in ("background", "plane"):
            return 0, width, 0, height
        r, cx, cy = self.radius, self.params["cx"], self.params["cy"]
        return (
            max(0, int(math.floor(cx - r))),
            min(width, int(math.ceil(cx + r)) + 1),
            max(0, int(math.floor(cy - r))),
            min(height, int(math.ceil(cy + r)) + 1),
        )

    def disparity_bounds(self, x0: float, x1: float, y0: float, y1: float) -> tuple[float, float]:
        """(min, max) of the surface over the box (the plane's at its corners, widened by the
        quadric term's bound ``|A|``)."""
        v = [self.a * x + self.b * y + self.c for x in (x0, x1) for y in (y0, y1)]
        extra = abs(self.quadric[0]) if self.quadric is not None else 0.0
        return float(min(v)) - extra, float(max(v)) + extra


@dataclass
class SyntheticScene:
    """A clean rendering (before photometric changes).

    Attributes:
        left, right: ``H x W x 3`` float32 in [0, 1].
        disparity: ``H x W`` float32 left-view ground truth (dense).
        noc: ``H x W`` bool, left pixels visible in the right view.
        layer_left, layer_right: ``H x W`` int index of the visible layer in each view.
        layers: the layers.
    """

    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    noc: np.ndarray
    layer_left: np.ndarray
    layer_right: np.ndarray
    layers: list[Layer]


def _value_noise(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """``h x w x 3`` multi-octave value noise in [0, 1], coloured between two random colours."""
    import cv2

    out = np.zeros((h, w), np.float32)
    total = 0.0
    base = rng.uniform(2, 12)
    for octave in range(4):
        cells = base * 2**octave
        gh, gw = max(2, int(h / max(h, w) * cells) + 2), max(2, int(w / max(h, w) * cells) + 2)
        grid = rng.random((gh, gw), dtype=np.float32)
        weight = 0.7**octave
        out += weight * cv2.resize(
            grid, (w, h), interpolation=cv2.INTER_CUBIC if octave < 2 else cv2.INTER_LINEAR
        )
        total += weight
    out = (out - out.min()) / max(1e-6, float(out.max() - out.min()))
    c0, c1 = rng.random(3).astype(np.float32), rng.random(3).astype(np.float32)
    return np.clip(c0 + out[:, :, None] * (c1 - c0), 0, 1)


def _photo_texture(rng: np.random.Generator, h: int, w: int, dirs: tuple[str, ...] = ()) -> np.ndarray:
    """A random crop of a photograph, rescaled by 0.5-2x, flipped at random, ``h x w x 3``."""
    import cv2

    bank = photo_bank(tuple(dirs))
    img = bank[int(rng.integers(len(bank)))]
    scale = float(rng.uniform(0.5, 2.0))
    ch, cw = min(img.shape[0], max(8, int(h / scale))), min(img.shape[1], max(8, int(w / scale)))
    y0, x0 = int(rng.integers(0, img.shape[0] - ch + 1)), int(rng.integers(0, img.shape[1] - cw + 1))
    crop = cv2.resize(img[y0 : y0 + ch, x0 : x0 + cw], (w, h), interpolation=cv2.INTER_LINEAR)
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    if rng.random() < 0.5:
        crop = crop[::-1]
    return np.ascontiguousarray(crop)


def _plane(rng: np.random.Generator, cfg: SyntheticConfig, lo: float, hi: float, cx: float, cy: float):
    """(a, b, c) of a plane whose disparity over the whole image stays inside [lo, hi]."""
    h, w = cfg.height, cfg.width
    dc = float(rng.uniform(lo, hi))
    if cfg.integer_fronto:
        return 0.0, 0.0, float(np.clip(round(dc), math.ceil(lo), math.floor(hi)))
    a, b = rng.uniform(-cfg.max_slant, cfg.max_slant, 2)
    # extremes of a (x - cx) + b (y - cy) over the image corners; shrink the slant until it fits
    corners_x = np.array([0, w - 1, 0, w - 1], np.float64) - cx
    corners_y = np.array([0, 0, h - 1, h - 1], np.float64) - cy
    span = a * corners_x + b * corners_y
    room = min(dc - lo, hi - dc)
    worst = float(np.abs(span).max())
    if worst > room:
        a, b = a * room / worst, b * room / worst
    return float(a), float(b), float(dc - a * cx - b * cy)


def _shape(rng: np.random.Generator, cfg: SyntheticConfig) -> tuple[str, dict[str, Any]]:
    h, w = cfg.height, cfg.width
    size = min(h, w)
    cx, cy = float(rng.uniform(-0.1, 1.1) * w), float(rng.uniform(-0.1, 1.1) * h)
    kind = str(rng.choice(["ellipse", "polygon", "quad"]))
    if kind == "ellipse":
        return kind, {
            "cx": cx,
            "cy": cy,
            "rx": float(rng.uniform(0.05, 0.35) * size),
            "ry": float(rng.uniform(0.05, 0.35) * size),
            "theta": float(rng.uniform(0, math.pi)),
        }
    n = 4 if kind == "quad" else int(rng.integers(3, 9))
    if kind == "quad":
        start = rng.uniform(0, 2 * math.pi)
        ang = start + np.sort(
            np.array([0, math.pi / 2, math.pi, 3 * math.pi / 2]) + rng.uniform(-0.3, 0.3, 4)
        )
    else:
        ang = np.sort(rng.uniform(0, 2 * math.pi, n))
    r = rng.uniform(0.08, 0.4, n) * size
    if kind == "quad":
        r = np.full(n, r[0]) * rng.uniform(0.8, 1.2, n)
    return kind, {"cx": cx, "cy": cy, "angles": ang, "vx": r * np.cos(ang), "vy": r * np.sin(ang)}


def _thin_shape(rng: np.random.Generator, cfg: SyntheticConfig) -> tuple[str, dict[str, Any]]:
    """A pole (near-vertical) or a wire (any angle, 1-3 px): a thin rotated rectangle as a 4-gon."""
    h, w = cfg.height, cfg.width
    size = min(h, w)
    cx, cy = float(rng.uniform(0, w)), float(rng.uniform(0, h))
    if rng.random() < 0.5:  # pole
        half_w, half_l = float(rng.uniform(1.0, 4.0)), float(rng.uniform(0.3, 0.8) * h)
        theta = math.pi / 2 + float(rng.uniform(-0.15, 0.15))
    else:  # wire
        half_w, half_l = float(rng.uniform(0.5, 1.5)), float(rng.uniform(0.4, 1.0) * size)
        theta = float(rng.uniform(-0.6, 0.6))
    return "polygon", _rect_params(cx, cy, half_l, half_w, theta)


def _rect_params(cx: float, cy: float, half_l: float, half_w: float, theta: float) -> dict[str, Any]:
    """Polygon parameters of a rectangle (half sizes along/across ``theta``) centred at (cx, cy)."""
    ct, st = math.cos(theta), math.sin(theta)
    corners = [(sl * half_l, sw * half_w) for sl, sw in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    vx = np.array([u * ct - v * st for u, v in corners])
    vy = np.array([u * st + v * ct for u, v in corners])
    ang = np.arctan2(vy, vx)
    order = np.argsort(ang)
    return {"cx": cx, "cy": cy, "angles": ang[order], "vx": vx[order], "vy": vy[order]}


def _curve(rng: np.random.Generator, layer: Layer, room: float, radius: float) -> None:
    """Give ``layer`` a quadric term of amplitude <= ``room`` (disparity stays in its band) whose x-slope
    keeps ``|dd/dx| <= 0.5`` over a disc of ``radius`` around the layer's centre."""
    amp_max = min(room, (0.5 - abs(layer.a)) * radius / 2.0)
    if amp_max <= 0.05:
        return
    q = rng.uniform(-1, 1, 3)
    q /= max(1.0, float(np.abs(q).sum()))
    amp = float(rng.uniform(0.3, 1.0) * amp_max)
    layer.quadric = (amp, float(q[0]), float(q[1]), float(q[2]), float(layer.params["cx"]),
                     float(layer.params["cy"]), float(radius))


def _texture(rng: np.random.Generator, cfg: SyntheticConfig, h: int, w: int) -> np.ndarray:
    """A layer's ``h x w x 3`` texture: photograph, value noise, or (realistic styles) nearly uniform."""
    if cfg.textureless_prob > 0 and rng.random() < cfg.textureless_prob:
        shade = _value_noise(rng, h, w)[:, :, :1]
        colour = rng.random(3).astype(np.float32)
        return np.clip(colour * (0.97 + 0.06 * shade), 0, 1).astype(np.float32)
    photo = rng.random() < cfg.photo_texture_prob
    return _photo_texture(rng, h, w, cfg.photo_dirs) if photo else _value_noise(rng, h, w)


def _texture_box(layer: Layer, h: int, w: int, pad: int) -> tuple[int, int, int, int]:
    """Left-view box ``(x0, x1, y0, y1)`` a layer's texture covers (beyond the image's right edge: the
    right view sees up to ``max_disparity`` px further)."""
    if layer.kind in ("background", "plane"):
        return 0, w + pad, 0, h
    r, p = layer.radius, layer.params
    return (max(0, int(math.floor(p["cx"] - r)) - 1), min(w + pad, int(math.ceil(p["cx"] + r)) + 2),
            max(0, int(math.floor(p["cy"] - r)) - 1), min(h, int(math.ceil(p["cy"] + r)) + 2))


def _road_layers(rng: np.random.Generator, cfg: SyntheticConfig, lo: float, hi: float) -> list[Layer]:
    """A road layout: a far plane, a ground plane from the horizon (its disparity reaching 70-100 % of
    the range at the bottom row), boxes and poles standing on the ground (fronto-parallel or turned
    about the vertical: ``d = a x + c``, equal to the ground's disparity at their base), wires."""
    h, w = cfg.height, cfg.width
    far = float(rng.uniform(lo, lo + 0.1 * (hi - lo)))
    horizon = float(rng.uniform(0.2, 0.6) * h)
    bottom = float(rng.uniform(0.7, 1.0) * (hi - far)) + far
    k = (bottom - far) / (h - 1 - horizon)
    layers = [Layer(0.0, 0.0, far, "background", {"cx": w / 2, "cy": h / 2}),
              Layer(0.0, k, far - k * horizon, "plane", {"cx": w / 2, "cy": h / 2})]
    for _ in range(int(rng.integers(2, 8))):
        base = float(rng.uniform(horizon + 2, h + 0.3 * h))
        d_base = min(hi, far + k * (base - horizon))
        cx = float(rng.uniform(0, w))
        if rng.random() < 0.35:  # pole
            half_w = float(rng.uniform(1.0, 3.0 + 0.04 * d_base))
            half_h = float(rng.uniform(0.3, 0.9) * (base - max(0.0, horizon - 0.3 * h))) / 2
        else:  # box (car, wall, kerb stone), its height and width grow with nearness
            half_w = float(rng.uniform(0.3, 1.5) * (4 + d_base))
            half_h = float(rng.uniform(0.2, 1.0) * (4 + d_base)) / 2
        params = _rect_params(cx, base - half_h, half_h, half_w, math.pi / 2)
        a = float(rng.uniform(-0.05, 0.05))
        # d stays <= d_base <= hi over the object, and >= far
        a = a if abs(a) * half_w < 0.5 * (d_base - far) else 0.0
        layers.append(Layer(a, 0.0, d_base - a * cx - abs(a) * half_w, "polygon", params))
    for _ in range(int(rng.integers(0, 3))):  # wires above the road
        params = _rect_params(float(rng.uniform(0, w)), float(rng.uniform(0, horizon + 0.2 * h)), 0.7 * w,
                              float(rng.uniform(0.5, 1.5)), float(rng.uniform(-0.3, 0.3)))
        layers.append(Layer(0.0, 0.0, float(rng.uniform(far, hi)), "polygon", params))
    if cfg.curved_prob > 0 and rng.random() < cfg.curved_prob:
        # a road crown: d = plane - A (u / w)^2, highest along the centre line (stays in [far, hi])
        amp = float(rng.uniform(0.0, 0.04) * (hi - far))
        layers[1].quadric = (amp, -1.0, 0.0, 0.0, w / 2, h - 1.0, float(w))
    return layers


def make_layers(rng: np.random.Generator, cfg: SyntheticConfig) -> list[Layer]:
    """A background plane and ``cfg.layers`` random shapes, nearer ones with larger disparities (or,
    with ``cfg.road_prob``, a road layout); curved, thin, textureless and specular layers as configured."""
    h, w = cfg.height, cfg.width
    pad = int(math.ceil(cfg.max_disparity)) + 4
    lo, hi = cfg.min_disparity, cfg.max_disparity - 1.0
    if cfg.road_prob > 0 and rng.random() < cfg.road_prob and not cfg.integer_fronto:
        layers = _road_layers(rng, cfg, lo, hi)
        for layer in layers:
            tx0, tx1, ty0, ty1 = _texture_box(layer, h, w, pad)
            layer.texture = _texture(rng, cfg, max(2, ty1 - ty0), max(2, tx1 - tx0))
            layer.tex_origin = (tx0, ty0)
            layer.specular = bool(cfg.specular_prob > 0 and rng.random() < cfg.specular_prob)
        return layers
    n = int(rng.integers(cfg.layers[0], cfg.layers[1] + 1))
    depth = np.sort(rng.random(n + 1))  # position of each layer's disparity band, background first
    depth[0] = min(depth[0], 0.35)
    layers = []
    for i in range(n + 1):
        band_lo = lo + (hi - lo) * depth[i] * 0.85
        band_hi = min(hi, band_lo + (hi - lo) * 0.2)
        if i == 0:
            kind, params = "background", {"cx": w / 2, "cy": h / 2}
        elif cfg.thin_prob > 0 and rng.random() < cfg.thin_prob:
            kind, params = _thin_shape(rng, cfg)
        else:
            kind, params = _shape(rng, cfg)
        curved = not cfg.integer_fronto and cfg.curved_prob > 0 and rng.random() < cfg.curved_prob
        a, b, c = _plane(rng, cfg, band_lo, band_hi, params["cx"], params["cy"])
        layer = Layer(a, b, c, kind, params)
        if curved:
            # the quadric's |A| bound must fit the band around the plane's extremes over the image
            dmin, dmax = layer.disparity_bounds(0, w - 1, 0, h - 1)
            room = min(dmin - band_lo, band_hi - dmax, 0.5 * (band_hi - band_lo))
            radius = float(max(w + pad, h)) if kind == "background" else layer.radius
            _curve(rng, layer, max(room, 0.0), max(radius, 1.0))
        tx0, tx1, ty0, ty1 = _texture_box(layer, h, w, pad)
        th, tw = max(2, ty1 - ty0), max(2, tx1 - tx0)
        layer.texture = _texture(rng, cfg, th, tw)
        layer.tex_origin = (tx0, ty0)
        layer.specular = bool(cfg.specular_prob > 0 and rng.random() < cfg.specular_prob)
        layers.append(layer)
    return layers


def render(layers: list[Layer], height: int, width: int) -> SyntheticScene:
    """Render both views, the ground truth and the non-occlusion mask of ``layers`` (see module docstring).

    Each layer is processed only inside its bounding box (left view) and the box's image under the
    plane (right view), which is exact because the shape test is false outside the box.
    """
    import cv2

    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    z_l = np.full((height, width), -np.inf, np.float32)
    z_r = np.full((height, width), -np.inf, np.float32)
    id_l = np.zeros((height, width), np.int32)
    id_r = np.zeros((height, width), np.int32)
    left = np.zeros((height, width, 3), np.float32)
    right = np.zeros((height, width, 3), np.float32)
    boxes = []
    for i, layer in enumerate(layers):
        tex = layer.texture
        x0, x1, y0, y1 = layer.bounds(height, width)
        if x0 >= x1 or y0 >= y1:
            boxes.append(None)
            continue
        # left view: the layer's surface at the pixel itself
        sy, sx = slice(y0, y1), slice(x0, x1)
        X, Y = xs[sy, sx], ys[sy, sx]
        d = layer.disparity(X, Y).astype(np.float32)
        zv, iv, lv = z_l[sy, sx], id_l[sy, sx], left[sy, sx]
        take = layer.inside(X, Y) & (d > zv)
        zv[take], iv[take] = d[take], i
        ox, oy = layer.tex_origin
        lv[take] = tex[y0 - oy : y1 - oy, x0 - ox : x1 - ox][take]
        # right view: exact inverse mapping x_l = (x_r + b y + c) / (1 - a), over the box's image
        if layer.kind in ("background", "plane"):
            rx0, rx1 = 0, width
        else:
            bx0, bx1 = layer.params["cx"] - layer.radius, layer.params["cx"] + layer.radius
            dlo, dhi = layer.disparity_bounds(bx0, bx1, y0, y1 - 1)
            rx0, rx1 = max(0, int(math.floor(bx0 - dhi)) - 1), min(width, int(math.ceil(bx1 - dlo)) + 2)
        boxes.append((y0, y1, rx0, rx1))
        if rx0 >= rx1:
            continue
        sx = slice(rx0, rx1)
        X, Y = xs[sy, sx], ys[sy, sx]
        xl = layer.to_left(X, Y).astype(np.float32)
        d_r = layer.disparity(xl, Y).astype(np.float32)
        zv, iv, rv = z_r[sy, sx], id_r[sy, sx], right[sy, sx]
        take = layer.inside(xl, Y) & (d_r > zv)
        zv[take], iv[take] = d_r[take], i
        sampled = cv2.remap(
            tex,
            xl - np.float32(ox),
            np.ascontiguousarray(Y - np.float32(oy)),
            interpolation=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REFLECT,
        )
        rv[take] = sampled[take]
    # non-occlusion: the left pixel's right-view position is in the image and no other layer is nearer there
    xr = xs - z_l
    noc = (xr >= 0) & (xr <= width - 1)
    for i, (layer, box) in enumerate(zip(layers, boxes, strict=True)):
        if box is None:
            continue
        y0, y1, rx0, rx1 = box
        sy = slice(y0, y1)
        XR, Y, Z = xr[sy], ys[sy], z_l[sy]
        cand = (XR >= rx0 - 1) & (XR <= rx1) & (id_l[sy] != i)
        if not cand.any():
            continue
        xl = layer.to_left(XR[cand], Y[cand])
        nearer = layer.inside(xl, Y[cand]) & (layer.disparity(xl, Y[cand]) > Z[cand] + 1e-4)
        nv = noc[sy]
        idx = np.flatnonzero(cand)[nearer]
        nv.reshape(-1)[idx] = False
    return SyntheticScene(left, right, z_l, noc, id_l, id_r, layers)


def photometric(rng: np.random.Generator, img: np.ndarray, cfg: SyntheticConfig) -> np.ndarray:
    """One view's camera response: per-channel gain, gamma, blur and noise; ``H x W x 3`` in [0, 1]."""
    import cv2

    out = img
    sigma = float(rng.uniform(0, cfg.blur_sigma))
    if sigma > 0.2:
        out = cv2.GaussianBlur(out, (0, 0), sigma)
    gain = rng.uniform(*cfg.gain) * rng.uniform(0.95, 1.05, 3)
    out = np.clip(out * gain.astype(np.float32), 0, 1) ** np.float32(rng.uniform(*cfg.gamma))
    noise = float(rng.uniform(0, cfg.noise_sigma))
    if noise > 0:
        out = out + rng.standard_normal(out.shape, dtype=np.float32) * noise
    if cfg.vignetting > 0:  # radial fall-off, its own strength and centre per view
        h, w = out.shape[:2]
        v = float(rng.uniform(0, cfg.vignetting))
        cx, cy = w / 2 * float(rng.uniform(0.9, 1.1)), h / 2 * float(rng.uniform(0.9, 1.1))
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / np.float32(cx * cx + cy * cy)
        out = out * (1.0 - v * r2)[:, :, None]
    return np.clip(out, 0, 1)


def add_specular(rng: np.random.Generator, sc: SyntheticScene) -> tuple[np.ndarray, np.ndarray]:
    """Highlights on the layers marked ``specular``: a Gaussian blob added where the layer is visible,
    centred at a surface point in the left view and, in the right view, displaced by a further 2-12 px
    from where the surface point is (a reflection lies at another depth than its surface). Returns new
    (left, right) ``H x W x 3`` images; the ground truth is unchanged (the surface's)."""
    left, right = sc.left.copy(), sc.right.copy()
    h, w = left.shape[:2]
    for i, layer in enumerate(sc.layers):
        if not layer.specular:
            continue
        ys, xs = np.nonzero(sc.layer_left == i)
        if len(xs) == 0:
            continue
        j = int(rng.integers(len(xs)))
        hx, hy = float(xs[j]), float(ys[j])
        sigma = float(rng.uniform(3, 15))
        strength = float(rng.uniform(0.3, 0.8))
        shift = float(rng.choice([-1, 1]) * rng.uniform(2, 12))
        hx_r = hx - float(layer.disparity(np.float64(hx), np.float64(hy))) + shift
        for img, ids, cx in ((left, sc.layer_left, hx), (right, sc.layer_right, hx_r)):
            y0, y1 = max(0, int(hy - 3 * sigma)), min(h, int(hy + 3 * sigma) + 1)
            x0, x1 = max(0, int(cx - 3 * sigma)), min(w, int(cx + 3 * sigma) + 1)
            if x0 >= x1 or y0 >= y1:
                continue
            yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
            blob = strength * np.exp(-((xx - cx) ** 2 + (yy - hy) ** 2) / np.float32(2 * sigma * sigma))
            img[y0:y1, x0:x1] += (blob * (ids[y0:y1, x0:x1] == i))[:, :, None]
    return np.clip(left, 0, 1), np.clip(right, 0, 1)


def _vertical_shift(img: np.ndarray, dy: float) -> np.ndarray:
    import cv2

    m = np.array([[1, 0, 0], [0, 1, dy]], np.float32)
    return cv2.warpAffine(
        img, m, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )


class SyntheticStereo(Dataset):
    """An unlimited, reproducible stream of synthetic stereo pairs in the datasets' sample convention.

    ``left``/``right`` are ``3 x H x W`` uint8 (like a camera), ``disparity`` dense float32,
    ``masks`` ``all`` and ``noc`` (exact), ``meta`` with ``family="synthetic"``, the seed, the index
    and the applied vertical shift.

    Args:
        length: nominal length (any index works; ``len`` only tells samplers how many make an epoch).
        seed: base seed; ``(seed, index)`` determines the sample.
        config: the scene distribution (:class:`SyntheticConfig`).
        transform: optional callable applied to each sample dict.
    """

    def __init__(
        self,
        length: int = 100_000,
        seed: int = 0,
        config: SyntheticConfig | None = None,
        transform: Any = None,
    ) -> None:
        self.length = int(length)
        self.seed = int(seed)
        self.config = config or SyntheticConfig()
        self.transform = transform

    def __len__(self) -> int:
        return self.length

    def rng(self, index: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, int(index)])

    def scene(self, index: int) -> SyntheticScene:
        """The clean rendering of sample ``index`` (before photometric changes)."""
        cfg = self.config
        return render(make_layers(self.rng(index), cfg), cfg.height, cfg.width)

    def __getitem__(self, index: int) -> dict[str, Any]:
        cfg = self.config
        rng = self.rng(index)
        sc = render(make_layers(rng, cfg), cfg.height, cfg.width)
        left, right = sc.left, sc.right
        if any(layer.specular for layer in sc.layers):
            left, right = add_specular(rng, sc)
        if cfg.photometric:
            left, right = photometric(rng, left, cfg), photometric(rng, right, cfg)
        dy = 0.0
        if cfg.vertical_shift_prob > 0 and rng.random() < cfg.vertical_shift_prob:
            dy = float(rng.uniform(-cfg.max_vertical_shift, cfg.max_vertical_shift))
            right = _vertical_shift(right, dy)

        def u8(img: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(
                np.ascontiguousarray(np.rint(img * 255).astype(np.uint8).transpose(2, 0, 1))
            )

        valid = np.isfinite(sc.disparity)  # numpy, not torch: torch ops thread-spin on busy CPUs
        sample = {
            "left": u8(left),
            "right": u8(right),
            "disparity": torch.from_numpy(sc.disparity),
            "valid": torch.from_numpy(valid),
            "masks": {"all": torch.from_numpy(valid.copy()), "noc": torch.from_numpy(sc.noc)},
            "meta": {
                "name": f"synthetic_{self.seed}_{index}",
                "family": "synthetic",
                "calibration": None,
                "disparity_scale": 1.0,
                "ndisp": int(math.ceil(cfg.max_disparity)),
                "noc_source": "exact (rendered)",
                "seed": self.seed,
                "index": int(index),
                "vertical_shift_px": dy,
                "layers": len(sc.layers),
            },
        }
        return self.transform(sample) if self.transform is not None else sample
