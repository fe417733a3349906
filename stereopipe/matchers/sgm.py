"""Semi-global matching: OpenCV's ``StereoSGBM`` behind the project's :class:`Matcher` interface.

What :meth:`SGMMatcher.match` does, in order:

1. Chooses the search window from the call's ``max_disparity``, the matcher's ``depth_range``, the
   calibration's ``ndisp`` or the image width (:func:`stereopipe.matchers.range.disparity_range`).
2. Runs ``cv2.StereoSGBM`` (mode SGBM, HH, SGBM_3WAY or HH4) with ``P1 = p1·C·b²``,
   ``P2 = p2·C·b²`` (``C`` channels, ``b`` block size), uniqueness, speckle and ``disp12MaxDiff``
   filtering, and converts OpenCV's x16 fixed point to float pixels with NaN for "no match".
   With ``pad_border`` (default) the images are first widened by repeating their edge columns, by the
   width of the band SGBM leaves unmatched (``min_disparity + num_disparities`` columns on the left,
   ``-min_disparity`` on the right), and the result is cropped back: pixels near the left edge are then
   matched over the disparities whose match stays inside the image instead of only filled in step 5.
   A match whose block does not lie wholly in the other image (within ``block_size // 2`` px of its
   edge, or in the repeated columns) is dropped as "no match". On the 17 held-out scenes of
   MODEL_CARD.md this moves the default SGM's mean bad-2 from 14.7 to 12.0 %.
   With ``photometric="auto"`` (default) SGBM runs twice, on the images and on their local-contrast
   normalisation (:mod:`stereopipe.matchers.photometric`, robust to exposure and lighting differences
   between the views), and the pass under which more pixels survive its uniqueness and speckle checks
   is kept (``info["photometric_used"]``); the later steps use that pass's input. On the same scenes
   this moves the mean bad-2 from 12.0 to 11.6 % (it takes the normalised pass on the three pairs shot
   with other exposure or lighting, and the raw one on the 14 others).
3. Optionally (``lr_check``) matches the right image against the left with
   ``cv2.ximgproc.createRightMatcher`` and invalidates left pixels whose right-view disparity differs by
   more than ``lr_tolerance`` px (occlusions, mismatches).
4. Optionally (``wls``) smooths and densifies with ``cv2.ximgproc`` 's weighted-least-squares filter
   guided by the left image.
5. Optionally (``fill_holes``, default on) fills the remaining invalid pixels from the background
   side: each takes the smaller of the nearest valid disparities to its left and right on its row
   (holes are mostly occlusions, which belong to the farther surface), then a 3x3 median smooths the
   filled pixels only.

Confidence (``MatchResult.confidence``, H x W float32 in [0, 1]), exactly:

- 0 at pixels with no SGBM match (including those filled in step 5) and at pixels step 3 rejected.
- Otherwise the *local agreement*: the fraction of the 24 neighbours in the 5x5 window that have
  a match within 1 px of the pixel's own disparity (isolated or noisy matches score low, matches
  inside a smooth surface score 1),
- multiplied, when the right disparity was computed (``lr_check`` or ``wls``), by the left-right
  agreement ``exp(-(Δ / lr_tolerance)²)`` with ``Δ = |d_L(x) − d_R(x − d_L(x))|``.
- With ``wls``, pixels that only the filter filled get ``0.5 ×`` the filter's own confidence map
  (``getConfidenceMap() / 255``).

It is not a probability; thresholds on it trade density for accuracy (``PointCloudStage.min_confidence``).
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import cv2
import numpy as np

from stereopipe.config import SGMParams
from stereopipe.errors import InputError, MatcherError
from stereopipe.geometry import RectifiedGeometry
from stereopipe.matchers.photometric import normalize_contrast
from stereopipe.matchers.range import DisparityRange, disparity_range
from stereopipe.results import MatchResult


class SGMTooSmallError(InputError):
    """Images smaller than SGM's block and search window; a matcher that runs SGM beside the network
    adds that to the message (:func:`sgm_part_of`)."""


def sgm_part_of(method: str, exc: SGMTooSmallError) -> InputError:
    """``exc`` said from a matcher that runs SGM as one of its parts (the fusions)."""
    return InputError(f"{exc} (--method {method} runs SGM beside the network; for the network alone: "
                      "--method cfpnet --no-fusion)")


#: SGBM modes by name (the names are ``stereopipe.config.SGM_MODES``).
MODES: dict[str, int] = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}


def _as_image(name: str, img: np.ndarray) -> np.ndarray:
    arr = np.asarray(img)
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (1, 3)):
        raise InputError(f"{name} image: expected H x W or H x W x 3, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        raise InputError(f"{name} image: expected uint8, got {arr.dtype}")
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    return np.ascontiguousarray(arr)


def _widen(img: np.ndarray, before: int, after: int) -> np.ndarray:
    """``img`` (H x W or H x W x C) with its first / last column repeated ``before`` / ``after`` times."""
    if before == 0 and after == 0:
        return img
    pad = ((0, 0), (before, after)) + ((0, 0),) * (img.ndim - 2)
    return np.pad(img, pad, mode="edge")


def _drop_outside(disparity: np.ndarray, sign: int, margin: int) -> None:
    """Set to NaN, in place, the pixels whose match ``x + sign * d`` falls in the repeated edge columns
    of ``pad_border`` or within ``margin`` px of the other image's edge (its block would leave the image).

    Args:
        disparity: H x W float32 px, NaN invalid. sign: -1 for the left view (match at ``x - d``), +1 for
            the right view (at ``x + d``). margin: px (half the block).
    """
    w = disparity.shape[1]
    with np.errstate(invalid="ignore"):
        x = np.arange(w, dtype=np.float32)[None, :] + sign * disparity
        disparity[(x < margin) | (x > w - 1 - margin)] = np.nan


def fill_background(disparity: np.ndarray) -> np.ndarray:
    """Fill NaN pixels with the smaller of the nearest valid disparities left and right on their row.

    Args:
        disparity: H x W float32, NaN invalid.

    Returns:
        H x W float32; rows with no valid pixel stay NaN.
    """
    d = disparity
    h, w = d.shape
    valid = np.isfinite(d)
    cols = np.arange(w)[None, :]
    left_idx = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    right_idx = np.minimum.accumulate(np.where(valid, cols, w)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(h)[:, None]
    left_val = np.where(left_idx >= 0, d[rows, np.clip(left_idx, 0, w - 1)], np.inf)
    right_val = np.where(right_idx < w, d[rows, np.clip(right_idx, 0, w - 1)], np.inf)
    fill = np.minimum(left_val, right_val)
    fill[~np.isfinite(fill)] = np.nan
    return np.where(valid, d, fill).astype(np.float32)


def local_agreement(disparity: np.ndarray, radius: int = 2, tolerance: float = 1.0) -> np.ndarray:
    """Fraction of the ``(2r+1)² − 1`` neighbours with a disparity within ``tolerance`` px (H x W float32).

    NaN pixels (and NaN neighbours) count as disagreeing; the result is 0 at NaN pixels.
    """
    d = disparity
    h, w = d.shape
    pad = np.pad(d, radius, mode="constant", constant_values=np.nan)
    count = np.zeros((h, w), dtype=np.float32)
    with np.errstate(invalid="ignore"):
        for dy in range(2 * radius + 1):
            for dx in range(2 * radius + 1):
                if dy == radius and dx == radius:
                    continue
                count += np.abs(pad[dy : dy + h, dx : dx + w] - d) <= tolerance
    n = (2 * radius + 1) ** 2 - 1
    return np.where(np.isfinite(d), count / n, 0.0).astype(np.float32)


class SGMMatcher:
    """OpenCV semi-global matching with derived range, optional LR check, WLS and hole filling.

    Args:
        params: the matching options, :class:`~stereopipe.config.SGMParams` (defaults: 3-way SGBM,
            block 5, hole filling, no LR check, no WLS).
        depth_range: optional ``(z_min, z_max)`` in the geometry's baseline units (metres) that sets
            the search window when the caller gives no ``max_disparity``.
        ndisp: optional disparity count from the calibration (used after ``depth_range``).
        keep_layers: also return, in ``MatchResult.layers``, ``raw`` (SGBM's disparity before any
            filtering or filling, NaN = no match) and ``lr_delta`` (the left-right difference
            ``|d_L(x) - d_R(x - d_L(x))|`` px, NaN where undefined; the right view is computed for it
            even without ``lr_check``). The output disparity is unchanged. The fusion stage uses these.
        **options: fields of :class:`~stereopipe.config.SGMParams` that replace those of ``params``
            (``SGMMatcher(lr_check=True)`` is ``SGMMatcher(SGMParams(lr_check=True))``).

    Raises:
        ConfigError: an unknown option or an invalid value. MatcherError: ``wls`` without
            opencv-contrib.
    """

    name = "sgm"

    def __init__(
        self,
        params: SGMParams | None = None,
        *,
        depth_range: tuple[float, float | None] | None = None,
        ndisp: int | None = None,
        keep_layers: bool = False,
        **options: Any,
    ) -> None:
        params = params if params is not None else SGMParams()
        self.params: SGMParams = params.replace(**options) if options else params
        if self.params.wls and not hasattr(cv2, "ximgproc"):
            raise MatcherError("the WLS filter needs opencv-contrib (cv2.ximgproc), which is not installed")
        self.depth_range = depth_range
        self.ndisp = ndisp
        self.keep_layers = bool(keep_layers)

    def __repr__(self) -> str:
        p = self.params
        return (
            f"SGMMatcher(mode={p.mode!r}, block_size={p.block_size}, lr_check={p.lr_check}, "
            f"wls={p.wls}, fill_holes={p.fill_holes}, photometric={p.photometric!r})"
        )

    def search_range(
        self, width: int, geometry: RectifiedGeometry | None = None, max_disparity: int | None = None
    ) -> DisparityRange:
        """The disparity window this matcher searches for an image ``width`` px wide along the baseline."""
        ndisp = self.ndisp if self.ndisp is not None else getattr(geometry, "ndisp", None)
        return disparity_range(width, geometry, max_disparity, self.depth_range, ndisp)

    def create(self, rng: DisparityRange, channels: int) -> cv2.StereoSGBM:
        """The configured ``cv2.StereoSGBM`` for a search window and channel count."""
        p = self.params
        area = channels * p.block_size * p.block_size
        return cv2.StereoSGBM_create(
            minDisparity=rng.min_disparity,
            numDisparities=rng.num_disparities,
            blockSize=p.block_size,
            P1=int(round(p.p1 * area)),
            P2=int(round(p.p2 * area)),
            disp12MaxDiff=p.disp12_max_diff,
            preFilterCap=p.pre_filter_cap,
            uniquenessRatio=p.uniqueness_ratio,
            speckleWindowSize=p.speckle_window_size,
            speckleRange=p.speckle_range,
            mode=MODES[p.mode],
        )

    def match(
        self,
        left: np.ndarray,
        right: np.ndarray,
        geometry: RectifiedGeometry | None = None,
        max_disparity: int | None = None,
    ) -> MatchResult:
        """Disparity of rectified ``left`` against ``right`` (H x W x 3 uint8 RGB or H x W grey).

        Returns:
            :class:`MatchResult` with H x W float32 disparity (px, NaN invalid), the confidence
            described in the module docstring, and ``info`` with the parameters, the search window,
            densities before and after each step (``density_raw``, ``density_lr``, ``density``),
            ``measured_fraction`` (valid pixels SGBM matched and the LR check kept) and
            ``filled_fraction`` (valid pixels that only WLS or hole filling gave), warnings and timings.

        Raises:
            InputError: images that are not uint8, differ in size, or are smaller than the block.
        """
        left = _as_image("left", left)
        right = _as_image("right", right)
        if left.shape != right.shape:
            raise InputError(f"left and right images differ in size: {left.shape} vs {right.shape}")
        vertical = bool(geometry is not None and geometry.vertical)
        if vertical:  # disparity along y: transpose so that SGBM's rows run along the baseline
            left = np.ascontiguousarray(np.swapaxes(left, 0, 1))
            right = np.ascontiguousarray(np.swapaxes(right, 0, 1))
        channels = 1 if left.ndim == 2 else left.shape[2]
        rng = self.search_range(left.shape[1], geometry, max_disparity)
        self._check_size(left.shape[:2], rng, vertical)
        for w in rng.warnings:
            warnings.warn(w, stacklevel=2)
        disp, conf, info, layers = self._match(left, right, rng, channels)
        if vertical:
            disp, conf = np.ascontiguousarray(disp.T), np.ascontiguousarray(conf.T)
            layers = {k: np.ascontiguousarray(v.T) for k, v in layers.items()}
        info.update(
            min_disparity=rng.min_disparity,
            num_disparities=rng.num_disparities,
            range_source=rng.source,
            warnings=list(rng.warnings),
            vertical=vertical,
        )
        return MatchResult(disparity=disp, confidence=conf, info=info, layers=layers)

    def _check_size(self, shape: tuple[int, ...], rng: DisparityRange, vertical: bool) -> None:
        """Refuse images too small for the block and the search window (OpenCV fails or crashes on them):
        at least ``block_size`` across and ``block_size + |min_disparity| + num_disparities`` along the
        baseline."""
        b = self.params.block_size
        across, along = shape
        need = b + abs(rng.min_disparity) + rng.num_disparities
        if across < b or along < need:
            w, h = (across, along) if vertical else (along, across)
            offset = f" + {abs(rng.min_disparity):.6g} px of minimum disparity" if rng.min_disparity else ""
            raise SGMTooSmallError(f"the images are {w}x{h} px, too small for SGM: it needs at least {need:.6g} px "
                             f"along the baseline ({b} px block{offset} + {rng.num_disparities:.6g} disparities) "
                             f"and {b} px across")

    def _match(
        self, left: np.ndarray, right: np.ndarray, rng: DisparityRange, channels: int
    ) -> tuple[np.ndarray, np.ndarray, dict[str, Any], dict[str, np.ndarray]]:
        p = self.params
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        sgbm = self.create(rng, channels)
        w = left.shape[1]
        # the band SGBM leaves unmatched, in the left view (the right view's is mirrored)
        band_left = max(0, rng.min_disparity + rng.num_disparities) if p.pad_border else 0
        band_right = max(0, -rng.min_disparity) if p.pad_border else 0
        lo, hi = rng.min_disparity, rng.max_disparity

        def left_pass(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            try:
                raw = sgbm.compute(a, b)
            except cv2.error as exc:
                raise MatcherError(f"StereoSGBM failed on {left.shape} images: {exc}") from exc
            d = raw[:, band_left : band_left + w].astype(np.float32) / 16.0
            d[(d < lo) | (d > hi)] = np.nan
            if p.pad_border:
                _drop_outside(d, -1, p.block_size // 2)
            return d

        # which input SGBM matches (SGMParams.photometric): in "auto", the one with more checked matches
        inputs: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        if p.photometric in ("auto", "raw"):
            inputs["raw"] = (left, right)
        if p.photometric in ("auto", "normalized"):
            inputs["normalized"] = (normalize_contrast(left), normalize_contrast(right))
        wide = {name: (_widen(a, band_left, band_right), _widen(b, band_left, band_right))
                for name, (a, b) in inputs.items()}
        passes = {name: left_pass(*pair) for name, pair in wide.items()}
        densities = {name: float(np.isfinite(d).mean()) for name, d in passes.items()}
        used = max(densities, key=lambda k: (densities[k], k == "raw"))
        disp = passes[used]
        match_left, match_right = inputs[used]
        timings["sgbm"] = time.perf_counter() - t0
        density_raw = densities[used]
        layers: dict[str, np.ndarray] = {"raw": disp.copy()} if self.keep_layers else {}

        lr_term = None
        raw_right = None
        density_lr = density_raw
        if p.lr_check or p.wls or self.keep_layers:
            t0 = time.perf_counter()
            right_matcher = cv2.ximgproc.createRightMatcher(sgbm)
            raw_right = right_matcher.compute(
                _widen(match_right, band_right, band_left), _widen(match_left, band_right, band_left)
            )
            raw_right = np.ascontiguousarray(raw_right[:, band_right : band_right + w])
            disp_r = -raw_right.astype(np.float32) / 16.0
            disp_r[(disp_r < lo) | (disp_r > hi)] = np.nan
            if p.pad_border:
                _drop_outside(disp_r, 1, p.block_size // 2)
            delta = _lr_difference(disp, disp_r)
            if self.keep_layers:
                layers["lr_delta"] = delta.astype(np.float32)
            lr_term = np.exp(-np.square(np.nan_to_num(delta, nan=np.inf) / p.lr_tolerance))
            lr_term = lr_term.astype(np.float32)
            if p.lr_check:
                disp[~(delta <= p.lr_tolerance)] = np.nan
                density_lr = float(np.isfinite(disp).mean())
            timings["lr"] = time.perf_counter() - t0

        matched = np.isfinite(disp)
        conf = local_agreement(disp)
        if lr_term is not None and (p.lr_check or p.wls):
            conf *= lr_term

        if p.wls:
            t0 = time.perf_counter()
            wls = cv2.ximgproc.createDisparityWLSFilter(sgbm)
            wls.setLambda(p.wls_lambda)
            wls.setSigmaColor(p.wls_sigma)
            raw_left = np.where(matched, np.round(np.nan_to_num(disp) * 16), (lo - 1) * 16).astype(np.int16)
            # the filter drops SGBM's unmatched band itself: give it the widened canvas, crop back after
            # the raw pass's widened left image when it ran, else the same widening of the left image
            wide_left = wide["raw"][0] if "raw" in wide else _widen(left, band_left, band_right)
            guide = wide_left if wide_left.ndim == 2 else np.ascontiguousarray(wide_left[..., ::-1])
            cols = ((0, 0), (band_left, band_right))
            raw_left = np.pad(raw_left, cols, constant_values=(lo - 1) * 16)
            raw_right_w = np.pad(raw_right, cols, mode="edge")
            filtered = wls.filter(raw_left, guide, None, raw_right_w)[:, band_left : band_left + w]
            filtered = filtered.astype(np.float32) / 16.0
            wls_conf = wls.getConfidenceMap()[:, band_left : band_left + w]
            wls_conf = np.clip(wls_conf / 255.0, 0.0, 1.0).astype(np.float32)
            filtered[(filtered < lo) | (filtered > hi) | ~np.isfinite(filtered)] = np.nan
            conf = np.where(matched, conf, 0.5 * wls_conf)
            disp = filtered
            timings["wls"] = time.perf_counter() - t0

        before_fill = np.isfinite(disp)  # matched, or filled by WLS
        if p.fill_holes:
            t0 = time.perf_counter()
            filled = fill_background(disp)
            new = np.isfinite(filled) & ~before_fill
            if new.any():
                smooth = cv2.medianBlur(np.nan_to_num(filled, nan=0.0).astype(np.float32), 3)
                filled[new] = smooth[new]
            disp = filled
            timings["fill"] = time.perf_counter() - t0
        valid = np.isfinite(disp)
        conf = np.where(matched & valid, conf, 0.0).astype(np.float32)
        info: dict[str, Any] = {
            "mode": p.mode,
            "block_size": p.block_size,
            "P1": int(round(p.p1 * channels * p.block_size**2)),
            "P2": int(round(p.p2 * channels * p.block_size**2)),
            "uniqueness_ratio": p.uniqueness_ratio,
            "speckle": [p.speckle_window_size, p.speckle_range],
            "disp12_max_diff": p.disp12_max_diff,
            "lr_check": p.lr_check,
            "wls": p.wls,
            "fill_holes": p.fill_holes,
            "pad_border": p.pad_border,
            "photometric": p.photometric,
            "photometric_used": used,
            "density_raw_by_input": densities,
            "density_raw": density_raw,
            "density_lr": density_lr,
            "density": float(valid.mean()),
            "measured_fraction": float((valid & matched).mean()),
            "filled_fraction": float((valid & ~matched).mean()),
            "timings": timings,
        }
        return disp.astype(np.float32), conf, info, layers


def _lr_difference(disp_left: np.ndarray, disp_right: np.ndarray) -> np.ndarray:
    """``|d_L(x) − d_R(x − d_L(x))|`` per left pixel (H x W float32, NaN where either is undefined)."""
    h, w = disp_left.shape
    xs = np.arange(w, dtype=np.float32)[None, :] - disp_left
    ok = np.isfinite(xs)
    xr = np.clip(np.round(np.nan_to_num(xs, nan=-1.0)), -1, w).astype(np.int64)
    inside = ok & (xr >= 0) & (xr < w)
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    d_r = np.full((h, w), np.nan, dtype=np.float32)
    d_r[inside] = disp_right[rows[inside], xr[inside]]
    return np.abs(disp_left - d_r)
