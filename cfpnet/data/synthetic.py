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


@functools.lru_cache(maxsize=1)
def photo_bank() -> tuple[np.ndarray, ...]:
    """The texture photographs as ``H x W x 3`` float32 in [0, 1] (loaded once per process, <= 1024 px)."""
    import cv2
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
        img = img[:, :, :3].astype(np.float32) / 255.0
        s = 1024 / max(img.shape[:2])
        if s < 1:
            img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        out.append(np.ascontiguousarray(img))
    if not out:
        raise RuntimeError("no scikit-image sample photograph could be loaded for synthetic textures")
    return tuple(out)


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

    def disparity(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.a * x + self.b * y + self.c

    def inside(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bool array: points ``(x, y)`` (any float arrays of one shape) inside the shape."""
        if self.kind == "background":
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
        if self.kind == "background":
            return math.inf
        if self.kind == "ellipse":
            return float(max(p["rx"], p["ry"]))
        return float(np.hypot(p["vx"], p["vy"]).max())

    def bounds(self, height: int, width: int) -> tuple[int, int, int, int]:
        """Left-view pixel box ``(x0, x1, y0, y1)`` (end-exclusive, clipped) that holds the shape."""
        if self.kind == "background":
            return 0, width, 0, height
        r, cx, cy = self.radius, self.params["cx"], self.params["cy"]
        return (
            max(0, int(math.floor(cx - r))),
            min(width, int(math.ceil(cx + r)) + 1),
            max(0, int(math.floor(cy - r))),
            min(height, int(math.ceil(cy + r)) + 1),
        )

    def disparity_bounds(self, x0: float, x1: float, y0: float, y1: float) -> tuple[float, float]:
        """(min, max) of the plane over the box (attained at its corners)."""
        v = [self.disparity(np.float64(x), np.float64(y)) for x in (x0, x1) for y in (y0, y1)]
        return float(min(v)), float(max(v))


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


def _photo_texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A random crop of a photograph, rescaled by 0.5-2x, flipped at random, ``h x w x 3``."""
    import cv2

    bank = photo_bank()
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


def make_layers(rng: np.random.Generator, cfg: SyntheticConfig) -> list[Layer]:
    """A background plane and ``cfg.layers`` random shapes, nearer ones with larger disparities."""
    h, w = cfg.height, cfg.width
    pad = int(math.ceil(cfg.max_disparity)) + 4
    lo, hi = cfg.min_disparity, cfg.max_disparity - 1.0
    n = int(rng.integers(cfg.layers[0], cfg.layers[1] + 1))
    depth = np.sort(rng.random(n + 1))  # position of each layer's disparity band, background first
    depth[0] = min(depth[0], 0.35)
    layers = []
    for i in range(n + 1):
        band_lo = lo + (hi - lo) * depth[i] * 0.85
        band_hi = min(hi, band_lo + (hi - lo) * 0.2)
        if i == 0:
            kind, params = "background", {"cx": w / 2, "cy": h / 2}
        else:
            kind, params = _shape(rng, cfg)
        a, b, c = _plane(rng, cfg, band_lo, band_hi, params["cx"], params["cy"])
        layer = Layer(a, b, c, kind, params)
        if kind == "background":
            tx0, tx1, ty0, ty1 = 0, w + pad, 0, h
        else:  # the shape's box, not clipped to the left image: the right view sees beyond its right edge
            r = layer.radius
            tx0, tx1 = (
                max(0, int(math.floor(params["cx"] - r)) - 1),
                min(w + pad, int(math.ceil(params["cx"] + r)) + 2),
            )
            ty0, ty1 = (
                max(0, int(math.floor(params["cy"] - r)) - 1),
                min(h, int(math.ceil(params["cy"] + r)) + 2),
            )
        th, tw = max(2, ty1 - ty0), max(2, tx1 - tx0)
        photo = rng.random() < cfg.photo_texture_prob
        layer.texture = _photo_texture(rng, th, tw) if photo else _value_noise(rng, th, tw)
        layer.tex_origin = (tx0, ty0)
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
        if layer.kind == "background":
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
        xl = ((X + layer.b * Y + layer.c) / (1.0 - layer.a)).astype(np.float32)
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
        xl = (XR[cand] + layer.b * Y[cand] + layer.c) / (1.0 - layer.a)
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
    return np.clip(out, 0, 1)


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
