"""Typed configuration of the pipeline: one dataclass per stage, validated once, loaded from YAML.

The same objects serve the library, the ``--config`` YAML file and the CLI flags (which replace
fields of the loaded configuration, in ``stereopipe.cli.process``)::

    stages:
      - rectify: {alpha: 0}
      - disparity: {method: sgm, mode: sgbm_3way}     # = {method: sgm, sgm: {mode: sgbm_3way}}
      - depth
      - pointcloud: {voxel_size: 0.005}
      - mesh: {method: poisson}
    ascii_ply: false                                  # ProcessConfig's own keys, all optional

Every config is a frozen dataclass whose ``__post_init__`` checks each field and raises
:class:`~stereopipe.errors.ConfigError` naming the field and what was expected; ``from_dict``
names an unknown key together with the known ones. This module imports neither torch nor cv2.

Example: ``DisparityConfig.from_dict({"method": "sgm", "fuson": True})`` raises
``ConfigError: stage 'disparity': unknown option 'fuson' (known: method, max_disparity, ...)``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from stereopipe.errors import ConfigError

# Choices of the stages' string options (tests/test_config.py checks them against the stages).
RECTIFY_INTERPOLATIONS = ("linear", "cubic", "nearest")
RECTIFY_BACKENDS = ("auto", "cv2", "kornia")
DISPARITY_METHODS = ("sgm", "cfpnet", "fusion", "auto", "compare")
SGM_MODES = ("sgbm", "hh", "sgbm_3way", "hh4")
#: What SGM matches (``SGMParams.photometric``).
SGM_PHOTOMETRIC = ("auto", "raw", "normalized")
#: refinements of the fused disparity (stereopipe.fusion.refine.REFINE_METHODS and the CLI's choices are this)
FUSION_REFINE = ("wmf", "wmf-confident", "none")
#: the refinement of the fused map that runs unless told otherwise (:mod:`stereopipe.fusion.refine`)
DEFAULT_FUSION_REFINE = "wmf"
#: how CFP-Net's disparity is finished (stereopipe.matchers.subpixel.SUBPIXEL_METHODS and the CLI's choices are this)
CFPNET_SUBPIXEL = ("cost", "none")
CFPNET_DTYPES = ("auto", "float32", "fp32", "float16", "fp16", "bfloat16", "bf16")
MESH_METHODS = ("grid", "poisson", "ball_pivoting")
CLOUD_NORMALS = ("grid", "knn", "none")
CLOUD_OUTLIERS = ("grid", "statistical", "none")
#: output file formats (``--cloud-format``, ``--mesh-format``; the writers are in stereopipe.export)
CLOUD_FORMATS = ("ply", "pcd", "xyz")
MESH_FORMATS = ("ply", "obj", "glb")
#: Largest SGM block side accepted (OpenCV's penalties P1, P2 grow with its square and must fit an int).
MAX_SGM_BLOCK = 255
#: Largest C int: every integer that reaches OpenCV must fit one.
INT_MAX = 2**31 - 1
#: Largest SGM penalty ``P2 = p2 · channels · block_size²`` (for 3 channels): OpenCV's SGBM keeps its
#: path costs in 16 bits, and with a larger P2 it silently matches nothing (measured: density 0 on
#: Middlebury venus at P2 = 32775, block 5). The default p2 is 32: P2 = 2400.
MAX_SGM_P2 = 32767
#: Largest SGM speckle range (px): OpenCV's disparities are int16 in 1/16 px, so no two differ by more
#: than 4096 px (and it multiplies the range by 16 in a C int).
MAX_SPECKLE_RANGE = 4096
#: Largest SGM pre-filter cap: OpenCV stores the clipped value plus the cap (up to twice the cap) in a
#: uint8, so larger caps wrap around.
MAX_PRE_FILTER_CAP = 127
#: Largest neighbour count of the k-NN normals and the statistical outlier removal: Open3D's search
#: allocates, and the work grows with, N points x k; local surface fits use 10-100 (default 30, 20).
MAX_NEIGHBORS = 1000
#: Fewest neighbours of the k-NN normals: a plane needs 3 points (0 crashes Open3D).
MIN_KNN_NEIGHBORS = 3
#: Largest grid-normal averaging window (px): OpenCV's box filter buffers grow with it; wider windows
#: smooth across whole objects.
MAX_NORMAL_WINDOW = 255
#: Largest Poisson octree depth: memory grows up to 8x per level (typical 8-12; 16 resolves 65536
#: cells across, finer than any camera's pixel grid; 16 already takes ~4.5 GB on examples/teddy).
MAX_POISSON_DEPTH = 16
#: Largest CFP-Net confidence radius (bins): one pass over the image per bin; 4096 bins cover the widest
#: network range cfpnet.config.LIMITS allows.
MAX_CONFIDENCE_RADIUS = 4096


# ------------------------------------------------------------------------------------ checks


def _fail(where: str, name: str, expected: str, value: Any) -> ConfigError:
    shown = repr(value)
    if len(shown) > 80:  # a 4000-digit number or a long list: the start is enough
        shown = shown[:77] + "..."
    return ConfigError(f"{where}.{name}: expected {expected}, got {shown}")


def _options(data: Any, where: str) -> dict[str, Any]:
    """A stage's (or matcher's) options as a dict: None is none, anything but a mapping a ConfigError."""
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: options must be a mapping, got {data!r}")
    return dict(data)


def _check_keys(cls: type, data: Mapping[str, Any], where: str, hint: str = "") -> None:
    """Raise ConfigError naming every key of ``data`` that is not a field of ``cls`` (and the fields)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: options must be a mapping, got {data!r}")
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in data if k not in known]
    if unknown:
        noun = "option" if len(unknown) == 1 else "options"
        names = ", ".join(repr(str(k)) for k in unknown)
        raise ConfigError(f"{where}: unknown {noun} {names} (known: {', '.join(known)}){hint}")


def _is_number(v: Any) -> bool:
    """A finite int or float (not a bool): NaN and infinities are never a valid setting."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _int_in(where: str, name: str, v: Any, lo: int, hi: int, low: str = "", high: str = "") -> int:
    """``v`` if it is an integer in ``lo..hi``, else a ConfigError (``low``, ``high``: why the bound)."""
    if not (_is_int(v) and v >= lo):
        raise _fail(where, name, f"an integer >= {lo}" + (f" ({low})" if low else ""), v)
    if v > hi:
        raise _fail(where, name, f"an integer <= {hi}" + (f" ({high})" if high else ""), v)
    return v


def _bool(where: str, name: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise _fail(where, name, "true or false", v)
    return v


def _choice(where: str, name: str, v: Any, choices: Sequence[str]) -> str:
    if not isinstance(v, str) or v.lower() not in choices:
        raise _fail(where, name, f"one of {', '.join(choices)}", v)
    return v.lower()


def _range(where: str, name: str, v: Any, open_ends: bool) -> tuple[Any, Any] | None:
    """``None`` or a ``(low, high)`` pair of positive numbers with low < high (None ends if ``open_ends``)."""
    if v is None:
        return None
    what = "[z_min, z_max] in metres with 0 < z_min < z_max" + (" (either may be null)" if open_ends else "")
    if isinstance(v, (str, bytes)) or not isinstance(v, Sequence) or len(v) != 2:
        raise _fail(where, name, what, v)
    lo, hi = v
    for end, far in ((lo, False), (hi, True)):
        number = _is_number(end) or (far and end == math.inf)  # an infinite far end is allowed
        if not ((end is None and open_ends) or (number and end >= 0)):
            raise _fail(where, name, what, v)
    if lo is not None and hi is not None and not lo < hi:
        raise _fail(where, name, what, v)
    return (None if lo is None else float(lo), None if hi is None else float(hi))


def _set(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)  # normalising a field of a frozen dataclass in __post_init__


class _Config:
    """Shared loading of the stage configs: ``from_dict`` and ``replace``."""

    #: the stage type's name in the YAML ``stages`` list
    stage: ClassVar[str] = ""

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None, where: str | None = None) -> Any:
        """Build from a mapping (a YAML entry); unknown keys are named with the known ones."""
        where = where or f"stage '{cls.stage}'"
        data = _options(data, where)
        _check_keys(cls, data, where)
        return cls(**data)

    def replace(self, **changes: Any) -> Any:
        """A copy with ``changes`` applied (validated again)."""
        _check_keys(type(self), changes, f"stage '{self.stage}'")
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    def to_dict(self) -> dict[str, Any]:
        """Plain data (nested configs as mappings), as the YAML file would hold it."""
        return dataclasses.asdict(self)  # type: ignore[call-overload]


# ------------------------------------------------------------------------------------ stages


@dataclass(frozen=True)
class RectifyConfig(_Config):
    """Options of :class:`~stereopipe.rectify.stage.RectifyStage` (documented there)."""

    stage: ClassVar[str] = "rectify"

    alpha: float = 0.0
    interpolation: str = "linear"
    zero_disparity: bool = True
    device: str | None = None
    backend: str = "auto"
    fixed_point: bool = False

    def __post_init__(self) -> None:
        w = "rectify"
        if not (_is_number(self.alpha) and (self.alpha == -1 or 0 <= self.alpha <= 1)):
            raise _fail(w, "alpha", "-1 or a value in [0, 1]", self.alpha)
        _set(self, "alpha", float(self.alpha))
        _set(self, "interpolation", _choice(w, "interpolation", self.interpolation, RECTIFY_INTERPOLATIONS))
        _bool(w, "zero_disparity", self.zero_disparity)
        if self.device is not None and not isinstance(self.device, str):
            raise _fail(w, "device", "a torch device name (cpu, cuda, cuda:1) or null", self.device)
        _set(self, "backend", _choice(w, "backend", self.backend, RECTIFY_BACKENDS))
        _bool(w, "fixed_point", self.fixed_point)


@dataclass(frozen=True)
class SGMParams(_Config):
    """Options of :class:`~stereopipe.matchers.sgm.SGMMatcher` (OpenCV's SGBM plus post-processing).

    Attributes:
        mode: "sgbm", "hh", "sgbm_3way" (default) or "hh4".
        block_size: odd matching block size.
        p1, p2: smoothness penalties as factors of ``channels · block_size²`` (0 < p1 < p2).
        uniqueness_ratio, speckle_window_size, speckle_range, disp12_max_diff, pre_filter_cap: as in
            ``cv2.StereoSGBM_create``.
        lr_check: compute the right-view disparity and invalidate inconsistent pixels.
        lr_tolerance: largest left-right difference (px) kept by ``lr_check``.
        wls: apply ``cv2.ximgproc`` 's WLS disparity filter (uses the right-view disparity).
        wls_lambda, wls_sigma: the filter's smoothness and colour sensitivity.
        fill_holes: fill invalid pixels from the background side.
        pad_border: match the pixels near the image's left edge too. OpenCV's SGBM gives no disparity
            to the first ``min_disparity + num_disparities`` columns (and to the last ``-min_disparity``),
            whose full search window leaves the image; with this option the images are widened by
            repeating their edge columns first, so those pixels are matched over the disparities that
            stay inside the image (cost: that many more columns per SGBM pass).
        photometric: the input SGBM matches: "raw" (the images), "normalized" (each mixed with its
            local-contrast normalisation, robust to exposure and lighting differences between the views,
            :mod:`stereopipe.matchers.photometric`) or "auto" (default: both are matched and the one
            under which more pixels pass SGBM's uniqueness and speckle checks is kept; one more SGBM pass).
    """

    stage: ClassVar[str] = "disparity"

    mode: str = "sgbm_3way"
    block_size: int = 5
    p1: float = 8.0
    p2: float = 32.0
    uniqueness_ratio: int = 10
    speckle_window_size: int = 100
    speckle_range: int = 2
    disp12_max_diff: int = 1
    pre_filter_cap: int = 63
    lr_check: bool = False
    lr_tolerance: float = 1.0
    wls: bool = False
    wls_lambda: float = 8000.0
    wls_sigma: float = 1.5
    fill_holes: bool = True
    pad_border: bool = True
    photometric: str = "auto"

    def __post_init__(self) -> None:
        w = "sgm"
        _set(self, "mode", _choice(w, "mode", self.mode, SGM_MODES))
        _set(self, "photometric", _choice(w, "photometric", self.photometric, SGM_PHOTOMETRIC))
        if not (_is_int(self.block_size) and 1 <= self.block_size <= MAX_SGM_BLOCK and self.block_size % 2 == 1):
            raise _fail(w, "block_size", f"an odd integer in 1..{MAX_SGM_BLOCK}", self.block_size)
        if not (_is_number(self.p1) and _is_number(self.p2) and 0 < self.p1 < self.p2):
            raise ConfigError(f"{w}.p1, {w}.p2: expected 0 < p1 < p2, got p1={self.p1!r}, p2={self.p2!r}")
        if round(self.p2 * 3 * self.block_size**2) > MAX_SGM_P2:
            top = MAX_SGM_P2 / (3 * self.block_size**2)
            raise _fail(w, "p2", f"p2 · 3 · block_size² <= {MAX_SGM_P2}, i.e. p2 <= {top:.4g} for block_size "
                        f"{self.block_size} (OpenCV's SGBM keeps path costs in 16 bits and matches nothing "
                        "beyond)", self.p2)
        # every integer below reaches cv2.StereoSGBM_create as a C int
        _int_in(w, "uniqueness_ratio", self.uniqueness_ratio, 0, 99,
                high="a percentage; 100 crashes OpenCV's sgbm_3way mode")
        _int_in(w, "speckle_window_size", self.speckle_window_size, 0, INT_MAX, high="a C int")
        _int_in(w, "speckle_range", self.speckle_range, 0, MAX_SPECKLE_RANGE,
                high="pixels; OpenCV's disparities span at most 4096 px")
        _int_in(w, "pre_filter_cap", self.pre_filter_cap, 0, MAX_PRE_FILTER_CAP,
                high="OpenCV keeps twice the cap in 8 bits")
        if not (_is_int(self.disp12_max_diff) and -INT_MAX - 1 <= self.disp12_max_diff <= INT_MAX):
            raise _fail(w, "disp12_max_diff", "a C int (negative: off)", self.disp12_max_diff)
        for name in ("lr_check", "wls", "fill_holes", "pad_border"):
            _bool(w, name, getattr(self, name))
        for name in ("lr_tolerance", "wls_lambda", "wls_sigma"):
            if not (_is_number(getattr(self, name)) and getattr(self, name) > 0):
                raise _fail(w, name, "a number > 0", getattr(self, name))
            _set(self, name, float(getattr(self, name)))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None, where: str | None = None) -> SGMParams:
        return super().from_dict(data, where or "stage 'disparity', sgm")


@dataclass(frozen=True)
class CFPNetParams(_Config):
    """Options of :class:`~stereopipe.matchers.cfpnet.CFPNetMatcher` besides weights, device and dtype.

    Attributes:
        memory_limit_bytes: memory budget of the network (None: ``memory_fraction`` of what is free).
        memory_fraction: share of the free memory the network may use.
        on_memory: "downscale" (run at a lower resolution) or "refuse" when over the budget.
        max_downscale: the largest down-scaling factor ``downscale`` may use.
        confidence_radius: half-width (disparity bins) of the probability mass that is the confidence.
        outside_right: "keep" or "drop" disparities that point outside the right image.
        range_downscale: down-scale when the search range exceeds the network's.
        adaptive_bins: search only the requested range with a shallower cost volume (true), always the
            weights' full range (false), or as the weights' metadata says (null, the default).
        regression_radius: the soft-argmin over +-R bins around the most likely disparity (an integer
            R >= 0), over all bins ("full"), or as the weights' metadata says (null, the default).
        subpixel: "cost" (the disparity refined against the full-resolution matching cost), "none" (the
            network's regression as is), or as the weights' metadata says (null, the default: "cost" for
            the shipped weights).
    """

    stage: ClassVar[str] = "disparity"

    memory_limit_bytes: int | None = None
    memory_fraction: float = 0.8
    on_memory: str = "downscale"
    max_downscale: float = 4.0
    confidence_radius: int = 2
    outside_right: str = "keep"
    range_downscale: bool = False
    adaptive_bins: bool | None = None
    regression_radius: int | str | None = None
    subpixel: str | None = None

    def __post_init__(self) -> None:
        w = "cfpnet"
        if self.memory_limit_bytes is not None and not (_is_int(self.memory_limit_bytes)
                                                        and self.memory_limit_bytes > 0):
            raise _fail(w, "memory_limit_bytes", "a positive integer or null", self.memory_limit_bytes)
        if not (_is_number(self.memory_fraction) and 0 < self.memory_fraction <= 1):
            raise _fail(w, "memory_fraction", "a number in (0, 1]", self.memory_fraction)
        _set(self, "on_memory", _choice(w, "on_memory", self.on_memory, ("downscale", "refuse")))
        if not (_is_number(self.max_downscale) and self.max_downscale >= 1):
            raise _fail(w, "max_downscale", "a number >= 1", self.max_downscale)
        _int_in(w, "confidence_radius", self.confidence_radius, 0, MAX_CONFIDENCE_RADIUS,
                high="disparity bins; more than any network's range")
        _set(self, "outside_right", _choice(w, "outside_right", self.outside_right, ("keep", "drop")))
        _bool(w, "range_downscale", self.range_downscale)
        if self.adaptive_bins is not None and not isinstance(self.adaptive_bins, bool):
            raise _fail(w, "adaptive_bins", "true, false or null", self.adaptive_bins)
        r = self.regression_radius
        if not (r is None or r == "full" or (_is_int(r) and 0 <= r <= MAX_CONFIDENCE_RADIUS)):
            raise _fail(w, "regression_radius", f"an integer 0-{MAX_CONFIDENCE_RADIUS}, \"full\" or null", r)
        if self.subpixel is not None:
            _set(self, "subpixel", _choice(w, "subpixel", self.subpixel, CFPNET_SUBPIXEL))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None, where: str | None = None) -> CFPNetParams:
        return super().from_dict(data, where or "stage 'disparity', cfpnet")


@dataclass(frozen=True)
class DisparityConfig(_Config):
    """The disparity stage: which matcher (see :func:`stereopipe.matchers.select.select_matcher`) and how.

    Attributes:
        method: "sgm", "cfpnet", "fusion" (both, combined per pixel by the learned fusion model), "auto"
            (the best of these by the shipped validation records) or "compare".
        max_disparity: search bound in pixels (None: derived from the rig, ``depth_range`` or width).
        depth_range: ``(z_min, z_max)`` in metres that sets the search range.
        weights: CFP-Net checkpoint path or shipped name (None: the shipped default).
        device, dtype: where and in what precision the network runs (``auto``: bfloat16 on CPUs with
            native bf16, float32 elsewhere; see :class:`~stereopipe.matchers.cfpnet.CFPNetMatcher`).
        fusion: for ``cfpnet``: the confidence-threshold rule that takes SGM where the network is
            unsure (None: on exactly when the weights' validation record shows that it helps).
        fusion_weights: the learned fusion model of ``method: fusion`` (None: the shipped one).
        fusion_refine: the refinement of the fused map (:mod:`stereopipe.fusion.refine`): ``"wmf"``
            (default: an image-guided weighted median), ``"wmf-confident"`` (the same, but only the pixels
            the fusion is confident of vote) or ``"none"``.
        fallback: fall back to SGM when CFP-Net fails (None: yes for ``auto``, no for ``cfpnet``).
        sgm, cfpnet: the matchers' own options. In YAML, options of the matcher that ``method``
            names may also be given flat (``{method: sgm, mode: hh}``).
    """

    stage: ClassVar[str] = "disparity"

    method: str = "auto"
    max_disparity: int | None = None
    depth_range: tuple[float, float] | None = None
    weights: str | None = None
    device: str = "cpu"
    dtype: str = "auto"
    fusion: bool | None = None
    fusion_weights: str | None = None
    fusion_refine: str = DEFAULT_FUSION_REFINE
    fallback: bool | None = None
    sgm: SGMParams = field(default_factory=SGMParams)
    cfpnet: CFPNetParams = field(default_factory=CFPNetParams)

    def __post_init__(self) -> None:
        w = "disparity"
        _set(self, "method", _choice(w, "method", self.method, DISPARITY_METHODS))
        if self.max_disparity is not None and not (_is_int(self.max_disparity) and self.max_disparity >= 1):
            raise _fail(w, "max_disparity", "a positive integer (pixels) or null", self.max_disparity)
        _set(self, "depth_range", _range(w, "depth_range", self.depth_range, open_ends=False))
        if self.depth_range is not None and self.depth_range[0] <= 0:
            raise _fail(w, "depth_range", "[z_min, z_max] in metres with 0 < z_min < z_max", self.depth_range)
        if isinstance(self.weights, Path):
            _set(self, "weights", str(self.weights))
        if self.weights is not None and not isinstance(self.weights, str):
            raise _fail(w, "weights", "a checkpoint path or shipped name, or null", self.weights)
        if isinstance(self.fusion_weights, Path):
            _set(self, "fusion_weights", str(self.fusion_weights))
        if self.fusion_weights is not None and not isinstance(self.fusion_weights, str):
            raise _fail(w, "fusion_weights", "a fusion model path (.safetensors), or null", self.fusion_weights)
        _set(self, "fusion_refine", _choice(w, "fusion_refine", self.fusion_refine, FUSION_REFINE))
        if not isinstance(self.device, str) or not self.device:
            raise _fail(w, "device", "a torch device name (cpu, cuda, cuda:1)", self.device)
        _set(self, "dtype", _choice(w, "dtype", self.dtype, CFPNET_DTYPES))
        for name in ("fusion", "fallback"):
            if getattr(self, name) is not None:
                _bool(w, name, getattr(self, name))
        if self.method == "auto" and self.fallback is False:
            raise _fail(w, "fallback", "true or null with method 'auto' (it always falls back to SGM)", False)
        if isinstance(self.sgm, Mapping):
            _set(self, "sgm", SGMParams.from_dict(self.sgm))
        if isinstance(self.cfpnet, Mapping):
            _set(self, "cfpnet", CFPNetParams.from_dict(self.cfpnet))
        if not isinstance(self.sgm, SGMParams):
            raise _fail(w, "sgm", "SGM options (a mapping)", self.sgm)
        if not isinstance(self.cfpnet, CFPNetParams):
            raise _fail(w, "cfpnet", "CFP-Net options (a mapping)", self.cfpnet)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None, where: str | None = None) -> DisparityConfig:
        """Build from a mapping; keys of the matcher that ``method`` names may be given flat."""
        where = where or "stage 'disparity'"
        data = _options(data, where)
        for key, what in (("sgm", "SGM"), ("cfpnet", "CFP-Net")):
            if data.get(key) is not None and not isinstance(data[key], Mapping):
                raise ConfigError(f"{where}: option '{key}' must be a mapping of {what} options, got {data[key]!r}")
        own = {f.name for f in dataclasses.fields(cls)}
        flat = {k: v for k, v in data.items() if k not in own}
        method = str(data.get("method", "auto")).lower()
        params: type[_Config] | None = {"sgm": SGMParams, "cfpnet": CFPNetParams}.get(method)
        params_fields = [f.name for f in dataclasses.fields(params)] if params else []
        params_known = set(params_fields)
        if flat and (params is None or not set(flat) <= params_known):
            hint = (f"; or an option of {method}: {', '.join(params_fields)}" if params is not None
                    else "; matcher options go under 'sgm:' or 'cfpnet:'")
            _check_keys(cls, {k: v for k, v in flat.items() if k not in params_known}, where, hint)
        for key in flat:
            data.pop(key)
        if flat:
            data[method] = {**(data.get(method) or {}), **flat}
        data["sgm"] = SGMParams.from_dict(data.get("sgm"), f"{where}, sgm")
        data["cfpnet"] = CFPNetParams.from_dict(data.get("cfpnet"), f"{where}, cfpnet")
        return cls(**data)


@dataclass(frozen=True)
class DepthConfig(_Config):
    """Options of :class:`~stereopipe.depth.DepthStage`: a depth range that drops pixels outside it."""

    stage: ClassVar[str] = "depth"

    z_range: tuple[float | None, float | None] | None = None
    device: str = "cpu"

    def __post_init__(self) -> None:
        _set(self, "z_range", _range("depth", "z_range", self.z_range, open_ends=True))
        if not isinstance(self.device, str) or not self.device:
            raise _fail("depth", "device", "a torch device name (cpu, cuda)", self.device)


@dataclass(frozen=True)
class PointCloudConfig(_Config):
    """Options of :class:`~stereopipe.pointcloud.PointCloudStage` (documented there).

    ``normals`` takes ``grid`` (default), ``knn`` or ``none``; ``true`` / ``false`` mean ``grid`` /
    ``none``. ``outliers`` takes ``grid`` (default: flying pixels on the depth grid), ``statistical``
    (Open3D, with ``outlier_neighbors`` / ``outlier_std``) or ``none``.
    """

    stage: ClassVar[str] = "pointcloud"

    z_range: tuple[float | None, float | None] | None = None
    min_confidence: float | str | None = None
    voxel_size: float | None = None
    outliers: str = "grid"
    max_depth_jump: float = 0.05
    hole_border: bool = True
    outlier_neighbors: int = 20
    outlier_std: float = 2.0
    normals: str = "grid"
    normal_window: int = 5
    normal_neighbors: int = 30

    def __post_init__(self) -> None:
        w = "pointcloud"
        _set(self, "z_range", _range(w, "z_range", self.z_range, open_ends=True))
        if self.min_confidence not in (None, "auto") and not (_is_number(self.min_confidence)
                                                              and 0 <= self.min_confidence <= 1):
            raise _fail(w, "min_confidence", "a number in [0, 1], 'auto' or null", self.min_confidence)
        if self.voxel_size is not None and not (_is_number(self.voxel_size) and self.voxel_size >= 0):
            raise _fail(w, "voxel_size", "a size in metres >= 0 or null", self.voxel_size)
        _set(self, "outliers", _choice(w, "outliers", self.outliers, CLOUD_OUTLIERS))
        if not (_is_number(self.max_depth_jump) and self.max_depth_jump > 0):
            raise _fail(w, "max_depth_jump", "a relative depth difference > 0 (0.05 = 5 %)", self.max_depth_jump)
        _set(self, "max_depth_jump", float(self.max_depth_jump))
        _bool(w, "hole_border", self.hole_border)
        _int_in(w, "outlier_neighbors", self.outlier_neighbors, 0, MAX_NEIGHBORS, high="Open3D's search grows with it")
        _int_in(w, "normal_neighbors", self.normal_neighbors, MIN_KNN_NEIGHBORS, MAX_NEIGHBORS,
                low="a plane needs 3 points", high="Open3D's search grows with it")
        if not (_is_number(self.outlier_std) and self.outlier_std > 0):
            raise _fail(w, "outlier_std", "a number > 0", self.outlier_std)
        if isinstance(self.normals, bool):  # the former on/off switch: on = the default method
            _set(self, "normals", "grid" if self.normals else "none")
        _set(self, "normals", _choice(w, "normals", self.normals, CLOUD_NORMALS))
        if not (_is_int(self.normal_window) and 1 <= self.normal_window <= MAX_NORMAL_WINDOW
                and self.normal_window % 2 == 1):
            raise _fail(w, "normal_window", f"an odd number of pixels in 1..{MAX_NORMAL_WINDOW}", self.normal_window)


@dataclass(frozen=True)
class MeshConfig(_Config):
    """Options of :class:`~stereopipe.mesh.MeshStage` (documented there).

    ``method`` is ``grid`` (default: the single view's pixel grid triangulated, with the
    ``max_depth_jump`` / ``max_edge`` discontinuity test), ``poisson`` or ``ball_pivoting``.
    """

    stage: ClassVar[str] = "mesh"

    method: str = "grid"
    poisson_depth: int = 9
    density_quantile: float = 0.05
    radii: tuple[float, ...] | None = None
    max_depth_jump: float = 0.05
    max_edge: float | None = None

    def __post_init__(self) -> None:
        w = "mesh"
        _set(self, "method", _choice(w, "method", self.method, MESH_METHODS))
        _int_in(w, "poisson_depth", self.poisson_depth, 1, MAX_POISSON_DEPTH,
                high="Open3D's octree: memory grows up to 8x per level; typical 8-12")
        if not (_is_number(self.density_quantile) and 0 <= self.density_quantile < 1):
            raise _fail(w, "density_quantile", "a number in [0, 1)", self.density_quantile)
        if self.radii is not None:
            if (isinstance(self.radii, (str, bytes)) or not isinstance(self.radii, Sequence)
                    or not self.radii or not all(_is_number(r) and r > 0 for r in self.radii)):
                raise _fail(w, "radii", "a list of ball radii in metres > 0, or null", self.radii)
            _set(self, "radii", tuple(float(r) for r in self.radii))
        if not (_is_number(self.max_depth_jump) and self.max_depth_jump > 0):
            raise _fail(w, "max_depth_jump", "a relative depth difference > 0 (0.05 = 5 %)", self.max_depth_jump)
        _set(self, "max_depth_jump", float(self.max_depth_jump))
        if self.max_edge is not None:
            if not (_is_number(self.max_edge) and self.max_edge > 0):
                raise _fail(w, "max_edge", "an edge length in metres > 0, or null", self.max_edge)
            _set(self, "max_edge", float(self.max_edge))


StageConfig = RectifyConfig | DisparityConfig | DepthConfig | PointCloudConfig | MeshConfig

#: stage type name (in YAML) -> its config class
STAGE_CONFIGS: dict[str, type[_Config]] = {
    c.stage: c for c in (RectifyConfig, DisparityConfig, DepthConfig, PointCloudConfig, MeshConfig)
}


# ---------------------------------------------------------------------------------- pipeline


@dataclass(frozen=True)
class PipelineConfig:
    """An ordered list of stage configs (what :meth:`stereopipe.pipeline.Pipeline.from_config` builds)."""

    stages: tuple[StageConfig, ...]

    def __post_init__(self) -> None:
        _set(self, "stages", tuple(self.stages))
        if not self.stages:
            raise ConfigError("config needs a non-empty 'stages' list")
        for i, s in enumerate(self.stages):
            if type(s) not in STAGE_CONFIGS.values():
                raise ConfigError(f"stages[{i}]: expected a stage config, got {s!r}")

    @classmethod
    def default(cls, method: str = "auto", mesh: bool = False) -> PipelineConfig:
        """The standard flow: rectify, disparity, depth, point cloud [, mesh].

        Raises:
            ConfigError: ``mesh`` not a bool (``mesh="no"`` would otherwise add a mesh).
        """
        _bool("pipeline", "mesh", mesh)
        stages: list[StageConfig] = [
            RectifyConfig(),
            DisparityConfig(method=method),
            DepthConfig(),
            # the matcher's advised threshold: SGM's hole-filled pixels (confidence 0) are dropped, the
            # fusion keeps pixels whose probability of being within 1 px is high enough
            PointCloudConfig(min_confidence="auto"),
        ]
        if mesh:
            stages.append(MeshConfig())
        return cls(tuple(stages))

    @classmethod
    def from_list(cls, entries: Any) -> PipelineConfig:
        """From the YAML ``stages`` list: stage names or one-key mappings ``{name: {options}}``."""
        if not isinstance(entries, list) or not entries:
            raise ConfigError("config needs a non-empty 'stages' list")
        stages = []
        for i, entry in enumerate(entries):
            if isinstance(entry, str):
                kind, options = entry, {}
            elif isinstance(entry, dict) and len(entry) == 1:
                kind, options = next(iter(entry.items()))
                options = {} if options is None else options
            else:
                raise ConfigError(f"stages[{i}]: expected a stage name or a one-key mapping, got {entry!r}")
            if kind not in STAGE_CONFIGS:
                raise ConfigError(f"unknown stage type '{kind}' (known: {', '.join(sorted(STAGE_CONFIGS))})")
            if not isinstance(options, dict):
                raise ConfigError(f"stages[{i}] ({kind}): options must be a mapping, got {options!r}")
            stages.append(STAGE_CONFIGS[kind].from_dict(options))
        return cls(tuple(stages))

    def get(self, stage: str) -> StageConfig | None:
        """The first stage config of type ``stage`` ("disparity", ...), or None."""
        return next((s for s in self.stages if s.stage == stage), None)

    def override(self, stage: str, **changes: Any) -> PipelineConfig:
        """A copy in which every ``stage`` config has ``changes`` applied (no such stage: unchanged)."""
        if not changes:
            return self
        return PipelineConfig(tuple(s.replace(**changes) if s.stage == stage else s for s in self.stages))

    def override_part(self, stage: str, part: str, **changes: Any) -> PipelineConfig:
        """A copy in which the ``part`` sub-configuration (e.g. ``cfpnet``) of every ``stage`` config has
        ``changes`` applied (no such stage: unchanged)."""
        if not changes:
            return self
        return PipelineConfig(tuple(s.replace(**{part: dataclasses.replace(getattr(s, part), **changes)})
                                    if s.stage == stage else s for s in self.stages))

    def with_stage(self, config: StageConfig) -> PipelineConfig:
        """A copy with ``config`` appended unless a stage of its type is already there."""
        if self.get(config.stage) is not None:
            return self
        return PipelineConfig((*self.stages, config))


@dataclass(frozen=True)
class ProcessConfig:
    """What ``stereopipe process`` runs: the pipeline plus how inputs are read and outputs written.

    Attributes:
        pipeline: the stages (YAML key ``stages``).
        rescale_calibration: scale the calibration's intrinsics to the images' size when they differ.
        calib_units: length unit of an OpenCV calibration's T where the file does not say.
        square_size: chessboard square side in ``calib_units`` for a calibration made in squares.
        gt: ground-truth disparity file (single pair) for metrics in the report.
        gt_scale: scale of an 8-bit Middlebury ground-truth image.
        ascii_ply: write PLY (and PCD) files as ASCII.
        cloud_format: the point cloud's file, ``cloud.<format>``: "ply" (default, binary float32),
            "pcd" or "xyz".
        mesh_format: the mesh's file, ``mesh.<format>``: "ply" (default), "obj" or "glb" (glTF, y up:
            the camera frame's y and z negated).
        max_pixels: most pixels (width x height) an input image may declare in its header; larger
            images are refused before decoding (default 100 megapixels).
        overlap: process a sequence's frames overlapped: decoding and each stage in a thread of its own,
            while two threads write the frames before (:mod:`stereopipe.streaming`; the same outputs as
            one frame after another).
    """

    pipeline: PipelineConfig = field(default_factory=PipelineConfig.default)
    rescale_calibration: bool = False
    calib_units: str | None = None
    square_size: float | None = None
    gt: str | None = None
    gt_scale: float | None = None
    ascii_ply: bool = False
    cloud_format: str = "ply"
    mesh_format: str = "ply"
    max_pixels: int = 100_000_000
    overlap: bool = True

    def __post_init__(self) -> None:
        w = "process"
        if isinstance(self.max_pixels, bool) or not isinstance(self.max_pixels, int) or self.max_pixels < 64:
            raise _fail(w, "max_pixels", "an integer >= 64", self.max_pixels)
        if not isinstance(self.pipeline, PipelineConfig):
            raise _fail(w, "pipeline", "a PipelineConfig", self.pipeline)
        _bool(w, "rescale_calibration", self.rescale_calibration)
        _bool(w, "ascii_ply", self.ascii_ply)
        _bool(w, "overlap", self.overlap)
        _set(self, "cloud_format", _choice(w, "cloud_format", self.cloud_format, CLOUD_FORMATS))
        _set(self, "mesh_format", _choice(w, "mesh_format", self.mesh_format, MESH_FORMATS))
        if self.calib_units is not None and not isinstance(self.calib_units, str):
            raise _fail(w, "calib_units", "a unit name (m, mm, squares) or null", self.calib_units)
        for name in ("square_size", "gt_scale"):
            v = getattr(self, name)
            if v is not None and not (_is_number(v) and v > 0):
                raise _fail(w, name, "a number > 0 or null", v)
        if isinstance(self.gt, Path):
            _set(self, "gt", str(self.gt))
        if self.gt is not None and not isinstance(self.gt, str):
            raise _fail(w, "gt", "a disparity file path or null", self.gt)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "config") -> ProcessConfig:
        """From the YAML document: ``stages`` (default: the default pipeline) and the other fields by name."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where}: expected a mapping at the top level")
        known = ["stages", *(f.name for f in dataclasses.fields(cls) if f.name != "pipeline")]
        unknown = [k for k in data if k not in known]
        if unknown:
            noun = "key" if len(unknown) == 1 else "keys"
            raise ConfigError(f"{where}: unknown {noun} {', '.join(map(repr, unknown))} (known: {', '.join(known)})")
        rest = {k: v for k, v in data.items() if k != "stages"}
        if "stages" not in data:  # only ProcessConfig's own keys (e.g. overlap): the default stages
            return cls(**rest)
        return cls(pipeline=PipelineConfig.from_list(data["stages"]), **rest)

    def replace(self, **changes: Any) -> ProcessConfig:
        """A copy with ``changes`` applied (validated again)."""
        return dataclasses.replace(self, **changes)


def load_config(path: str | Path) -> ProcessConfig:
    """Read a YAML configuration file (see the module docstring), with errors that name the file.

    The file must be a regular file of at most 1 MiB of UTF-8 text; YAML nested too deeply is refused.
    """
    import yaml

    from calib.errors import FileReadError
    from calib.image_file import read_file_bytes

    p = Path(path)
    try:
        raw = read_file_bytes(p, "a config", limit=1 << 20)
    except FileReadError as exc:
        raise ConfigError(str(exc).replace("no such file", "no such config file")) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text (byte {exc.start}); save the config as UTF-8") from None
    try:
        data = yaml.safe_load(text)
    except RecursionError:
        raise ConfigError(f"{p}: YAML nested too deeply") from None
    except (yaml.YAMLError, ValueError) as exc:  # ValueError: an integer of over 4300 digits, a bad date
        raise ConfigError(f"{p}: not valid YAML ({exc})") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping at the top level")
    try:
        return ProcessConfig.from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc
