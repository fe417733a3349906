"""Per-pixel evidence the fusion model reads: the candidates, their matching costs, SGM's checks.

Everything is computed at full resolution from the rectified pair, the network's
:class:`~stereopipe.results.MatchResult` and SGM's (run with ``keep_layers=True``), in O(H·W)
array operations (OpenCV box filters and remaps). :data:`FEATURE_NAMES` lists the channels in order;
each is scaled to roughly [-1, 1] so that one model serves images of any size and range.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from stereopipe.results import MatchResult

#: Offsets (px) around each candidate at which the full-resolution matching cost is sampled.
COST_OFFSETS: tuple[float, ...] = (-1.0, 0.0, 1.0)
#: Side of the square window the matching cost and the roughness are averaged over (px).
WINDOW = 5
#: Sides (px) of the boxes over which the network's agreement with SGM's checked matches is measured.
REGIONS: tuple[int, ...] = (31, 101)
#: Disparity differences and roughness are clipped at this many px before scaling to [-1, 1].
DIFF_CLIP = 8.0

FEATURE_NAMES: tuple[str, ...] = (
    "net_over_range",      # network disparity / number of disparities searched
    "sgm_over_range",      # SGM disparity (holes filled) / number of disparities
    "net_minus_sgm",       # clip(d_net - d_sgm, ±8) / 8
    "sgm_matched",         # 1 where SGBM itself found a match (not filled)
    "sgm_lr_agreement",    # exp(-Δ²) of SGM's left-right difference Δ (0 where undefined)
    "sgm_confidence",      # SGM's local-agreement confidence
    "net_confidence",      # the network's peak probability mass
    "net_valid",           # 1 where the network gave a disparity
    "border",              # min(x / d, 2) / 2: < 0.5 where the match falls left of the right image
    *(f"net_cost_{o:+g}" for o in COST_OFFSETS),  # matching cost at d_net + o
    *(f"sgm_cost_{o:+g}" for o in COST_OFFSETS),  # matching cost at d_sgm + o
    *(f"net_census_{o:+g}" for o in COST_OFFSETS),  # 5x5 census Hamming cost at round(d_net) + o / 24
    *(f"sgm_census_{o:+g}" for o in COST_OFFSETS),  # the same at round(d_sgm) + o
    *(f"agreement_{k}" for k in REGIONS),  # share of SGM's checked matches within 2 px of d_net, k x k box
    *(f"evidence_{k}" for k in REGIONS),   # share of pixels SGM matched and checked, k x k box
    "agreement_scene",     # the same share over the whole image
    "net_roughness",       # clip(5x5 std of d_net, 8) / 8
    "sgm_roughness",       # clip(5x5 std of d_sgm, 8) / 8
    "texture",             # 5x5 mean of |∂I/∂x| / 64
    "intensity",           # grey level / 255
)
#: Channels a gate (:mod:`stereopipe.fusion.weights`) reads after :data:`FEATURE_NAMES`: the third
#: candidate, SGM on the pair at half resolution (:mod:`stereopipe.fusion.coarse`), and its evidence.
COARSE_FEATURE_NAMES: tuple[str, ...] = (
    "coarse_over_range",   # half-resolution SGM disparity (holes filled) / number of disparities
    "coarse_minus_sgm",    # clip(d_coarse - d_sgm, ±8) / 8
    "coarse_minus_net",    # clip(d_coarse - d_net, ±8) / 8
    "coarse_matched",      # 1 where SGBM matched the pixel at half resolution
    *(f"coarse_cost_{o:+g}" for o in COST_OFFSETS),    # matching cost at d_coarse + o
    *(f"coarse_census_{o:+g}" for o in COST_OFFSETS),  # census cost at round(d_coarse) + o
    "coarse_roughness",    # clip(5x5 std of d_coarse, 8) / 8
)


def feature_names(candidates: int = 2) -> tuple[str, ...]:
    """The channels, in order, computed for ``candidates`` (2: network and SGM, the main model's; 3: also
    SGM at half resolution, a gate's)."""
    if candidates not in (2, 3):
        raise ValueError(f"the fusion's features are for 2 or 3 candidates, not {candidates!r}")
    return FEATURE_NAMES if candidates == 2 else FEATURE_NAMES + COARSE_FEATURE_NAMES


@dataclass
class Candidates:
    """The disparity candidates of a pair, NaN-free (a missing value takes another's).

    Attributes:
        net: H x W float32 network disparity (px).
        sgm: H x W float32 SGM disparity (px, holes filled).
        net_valid: H x W bool, the network's own value is used.
        sgm_valid: H x W bool, SGM's own value is used.
        coarse: H x W float32 half-resolution SGM disparity (px, holes filled; SGM's value where it has
            none), for a gate (:mod:`stereopipe.fusion.weights`); None otherwise.
    """

    net: np.ndarray
    sgm: np.ndarray
    net_valid: np.ndarray
    sgm_valid: np.ndarray
    coarse: np.ndarray | None = None


def candidates(net: MatchResult, sgm: MatchResult) -> Candidates:
    """Both disparity maps with each one's holes filled from the other (0 where both are missing)."""
    dn = np.asarray(net.disparity, dtype=np.float32)
    ds = np.asarray(sgm.disparity, dtype=np.float32)
    nv, sv = np.isfinite(dn), np.isfinite(ds)
    dn2 = np.where(nv, dn, np.where(sv, ds, 0.0)).astype(np.float32)
    ds2 = np.where(sv, ds, dn2).astype(np.float32)
    return Candidates(dn2, ds2, nv, sv)


def grey(image: np.ndarray) -> np.ndarray:
    """H x W float32 grey levels 0-255 of an H x W x 3 RGB or H x W uint8 image."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    return img.astype(np.float32)


#: Truncation of the absolute differences of the grey level and of its x-derivative in the matching cost.
TRUNCATION = (48.0, 24.0)


def _signal(g: np.ndarray) -> np.ndarray:
    """H x W x 2 float32: grey level and its horizontal derivative (Sobel / 4), each divided by its
    :data:`TRUNCATION`, the signal :func:`matching_cost` compares."""
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 4.0
    return cv2.merge([g / TRUNCATION[0], gx / TRUNCATION[1]])


def matching_cost(sig_left: np.ndarray, sig_right: np.ndarray, disparity: np.ndarray,
                  window: int = WINDOW) -> np.ndarray:
    """Mean over a ``window`` x ``window`` box (default WINDOW) of the truncated absolute difference
    between the left signal at x and the right signal at x - d (linear interpolation), scaled to [0, 1]
    (H x W float32).

    Args:
        sig_left, sig_right: H x W x 2 float32 from :func:`_signal`.
        disparity: H x W float32 (px); a match outside the right image costs 1.
    """
    h, w = disparity.shape
    map_x = np.arange(w, dtype=np.float32)[None, :] - disparity
    map_y = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w))
    warped = cv2.remap(sig_right, map_x, np.ascontiguousarray(map_y), cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=(-1e4, -1e4))
    diff = np.minimum(cv2.absdiff(sig_left, warped), 1.0)  # truncated, both channels in [0, 1]
    box = cv2.blur(diff, (window, window), borderType=cv2.BORDER_REFLECT)
    return 0.5 * (box[..., 0] + box[..., 1])


def census(g: np.ndarray, radius: int = 2) -> np.ndarray:
    """5x5 census transform of a grey image: H x W uint32, one bit per neighbour darker than the centre."""
    h, w = g.shape
    pad = np.pad(g, radius, mode="edge")
    out = np.zeros((h, w), dtype=np.uint32)
    bit = 0
    for dy in range(2 * radius + 1):
        for dx in range(2 * radius + 1):
            if dy == radius and dx == radius:
                continue
            out |= (pad[dy:dy + h, dx:dx + w] < g).astype(np.uint32) << np.uint32(bit)
            bit += 1
    return out


def census_cost(c_left: np.ndarray, c_right: np.ndarray, disparity: np.ndarray, window: int = WINDOW) -> np.ndarray:
    """``window`` x ``window`` mean (default WINDOW) of the Hamming distance between left census at x and
    right census at x - round(d), divided by 24 (H x W float32 in [0, 1]; 1 outside the right image)."""
    h, w = disparity.shape
    xr = np.arange(w)[None, :] - np.rint(disparity).astype(np.int64)
    inside = (xr >= 0) & (xr < w)
    ham = np.bitwise_count(c_left ^ np.take_along_axis(c_right, np.clip(xr, 0, w - 1), axis=1))
    ham = ham.astype(np.float32) / 24.0
    ham[~inside] = 1.0
    return cv2.blur(ham, (window, window), borderType=cv2.BORDER_REFLECT)


def local_std(d: np.ndarray) -> np.ndarray:
    """Standard deviation of ``d`` over a WINDOW x WINDOW box (H x W float32, px)."""
    k = (WINDOW, WINDOW)
    m = cv2.blur(d, k, borderType=cv2.BORDER_REFLECT)
    m2 = cv2.blur(d * d, k, borderType=cv2.BORDER_REFLECT)
    return np.sqrt(np.maximum(m2 - m * m, 0.0))


def fusion_features(
    left: np.ndarray,
    right: np.ndarray,
    net: MatchResult,
    sgm: MatchResult,
    num_disparities: int,
    coarse: tuple[np.ndarray, np.ndarray] | Callable[[], tuple[np.ndarray, np.ndarray]] | None = None,
    out: np.ndarray | None = None,
) -> tuple[np.ndarray, Candidates]:
    """The fusion model's input and the candidates it chooses between.

    Args:
        left, right: the rectified pair, H x W x 3 uint8 RGB (or H x W grey).
        net: the network's result (disparity px, confidence = peak mass).
        sgm: SGM's result with ``layers["raw"]`` and ``layers["lr_delta"]`` (``keep_layers=True``).
        num_disparities: the search range (px) both matchers were given.
        coarse: for a gate, ``(disparity, matched)`` of
            :func:`stereopipe.fusion.coarse.coarse_sgm` (H x W float32 px, NaN where none; H x W bool),
            or a function returning it, called once the other channels are filled (so that it may be
            computed meanwhile in another thread).
        out: a C x H x W float32 array to fill and return instead of a new one (a matcher keeps one per
            image size: a new array's first write page-faults, 0.1-0.3 s at 384x1248 here).

    Returns:
        ``(features, candidates)``: C x H x W float32 in ``feature_names(2 or 3)`` order, and
        :class:`Candidates`.
    """
    cand = candidates(net, sgm)
    names = feature_names(2 if coarse is None else 3)
    h, w = cand.net.shape
    scale = float(max(num_disparities, 1))
    raw = sgm.layers.get("raw")
    matched = np.isfinite(raw) if raw is not None else cand.sgm_valid
    delta = sgm.layers.get("lr_delta")
    lr = (np.exp(-np.square(np.nan_to_num(delta, nan=np.inf))) if delta is not None
          else np.zeros((h, w))).astype(np.float32)
    gl, gr = grey(left), grey(right)
    sl, sr = _signal(gl), _signal(gr)
    xs = np.arange(w, dtype=np.float32)[None, :]
    dmax = np.maximum(np.maximum(cand.net, cand.sgm), 1.0)
    shape = (len(names), h, w)
    reuse = out is not None and out.shape == shape and out.dtype == np.float32 and out.flags.c_contiguous
    feats = out if reuse else np.empty(shape, dtype=np.float32)  # filled in the order of names
    k = iter(range(len(names)))

    def put(value: np.ndarray | float) -> None:
        feats[next(k)] = value

    put(cand.net / scale)
    put(cand.sgm / scale)
    put(np.clip(cand.net - cand.sgm, -DIFF_CLIP, DIFF_CLIP) / DIFF_CLIP)
    put(matched)
    put(lr)
    put(np.nan_to_num(np.asarray(sgm.confidence, dtype=np.float32)))
    put(np.nan_to_num(np.asarray(net.confidence, dtype=np.float32)))
    put(cand.net_valid)
    put(np.minimum(xs / dmax, 2.0) / 2.0)
    for d in (cand.net, cand.sgm):
        for o in COST_OFFSETS:
            put(matching_cost(sl, sr, d + o))
    cl, cr = census(gl), census(gr)
    for d in (cand.net, cand.sgm):
        for o in COST_OFFSETS:
            put(census_cost(cl, cr, d + o))
    checked = (matched & (lr > np.exp(-1.0))).astype(np.float32)
    agree = checked * (np.abs(cand.net - cand.sgm) <= 2.0)
    boxes = [(cv2.blur(agree, (r, r)), cv2.blur(checked, (r, r))) for r in REGIONS]
    for a, m in boxes:
        put(a / np.maximum(m, 1e-3) * (m > 1e-3))
    for _, m in boxes:
        put(m)
    put(float(agree.sum() / max(checked.sum(), 1.0)))
    put(np.minimum(local_std(cand.net), DIFF_CLIP) / DIFF_CLIP)
    put(np.minimum(local_std(cand.sgm), DIFF_CLIP) / DIFF_CLIP)
    put(cv2.blur(np.abs(sl[..., 1]), (WINDOW, WINDOW)) * (TRUNCATION[1] / 64.0))
    put(gl / 255.0)
    if coarse is not None:
        dc, matched_c = coarse() if callable(coarse) else coarse
        cand.coarse = np.where(np.isfinite(dc), dc, cand.sgm).astype(np.float32)
        put(cand.coarse / scale)
        put(np.clip(cand.coarse - cand.sgm, -DIFF_CLIP, DIFF_CLIP) / DIFF_CLIP)
        put(np.clip(cand.coarse - cand.net, -DIFF_CLIP, DIFF_CLIP) / DIFF_CLIP)
        put(matched_c)
        for o in COST_OFFSETS:
            put(matching_cost(sl, sr, cand.coarse + o))
        for o in COST_OFFSETS:
            put(census_cost(cl, cr, cand.coarse + o))
        put(np.minimum(local_std(cand.coarse), DIFF_CLIP) / DIFF_CLIP)
    assert next(k, None) is None, "every feature channel is filled"
    return feats, cand
