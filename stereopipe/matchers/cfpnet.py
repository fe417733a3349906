"""`CFPNetMatcher`: the CFP-Net network as a :class:`~stereopipe.matchers.base.Matcher`.

Input: a rectified pair, H x W x 3 uint8 RGB (H x W or H x W x 1 grayscale is replicated to 3
channels), normalised as the weights' metadata says (ImageNet mean/std on RGB in [0, 1] by default).
The network pads to what it needs and crops back, so any size works.

Output (:class:`MatchResult`):

- ``disparity``: H x W float32 pixels, NaN where invalid: not finite, outside ``[0, max_disparity)``,
  or outside the rectified valid rectangle ``geometry.roi1`` when the images were resampled.
  Where ``x - d < 0`` (the match would fall left of the right image, so nothing can confirm it) the
  network's estimate is kept with confidence 0 (``outside_right="keep"``, the default, like SGM's
  filled holes: dense disparity, and the point cloud's confidence threshold drops these pixels) or
  set to NaN (``outside_right="drop"``).
- ``confidence``: H x W float32 in [0, 1], 0 where the disparity is invalid. It is the **softmax peak
  mass**: the probability the network's disparity distribution (softmax over the full-resolution
  cost volume) puts within +-``confidence_radius`` px (default 2) of its most likely disparity. A
  sharp unimodal peak gives ~1; a flat or multi-modal distribution gives ~0.
- ``info``: method, weights, device, dtype, ranges, memory estimate, scale, ``time_s`` and a
  ``timings`` breakdown, ``warnings``.

Memory policy: before running, the network's memory estimate (:mod:`cfpnet.memory`) at the input
size is compared with the limit (``memory_limit_bytes``, else ``memory_fraction`` of the available
RAM, or of the free GPU memory on CUDA). If it does not fit, ``on_memory="downscale"`` (default)
shrinks both images by the smallest factor that fits (at most ``max_downscale``), with a warning,
and scales the disparity back up (resized to H x W and multiplied by the factor);
``on_memory="refuse"`` raises :class:`MatcherError` instead, as does a factor beyond
``max_downscale``. Range policy: by default the images are matched at full size and a requested
``max_disparity`` beyond the network's own ``config.max_disparity`` only gives a warning (larger
disparities cannot be found). ``range_downscale=True`` shrinks the images instead, by ``max_disparity /
config.max_disparity``, so that the whole range can be searched (off by default: the lost detail
costs more than the range gains on real scenes, see ``benchmarks/README.md``).

The disparity is the soft-argmin over all disparities, or over a window of ``+-regression_radius`` px
around the most likely one (:mod:`cfpnet.model.regression`; the shipped weights' metadata asks for 4).

The network runs once per pair through its own forward, ``model(left, right, return_confidence=True,
confidence_radius=r, regression_radius=R)`` (the fast inference path of :mod:`cfpnet.model.fast` for a CFP-Net in eval
mode), which returns the disparity and the peak-mass confidence together.

Vertical rigs (``geometry.vertical``): the images are transposed so that the baseline runs along x,
matched, and the result transposed back (disparity along y, the first image as reference).
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from cfpnet.errors import CFPNetError
from cfpnet.hub import load, resolve_weights
from cfpnet.memory import estimate_memory
from cfpnet.model.regression import check_regression_radius
from cfpnet.model.search import narrowed_config, narrowed_search, search_bins
from cfpnet.normalise import IMAGENET_MEAN, IMAGENET_STD, normalise
from cfpnet.precision import cpu_has_native_bf16
from stereopipe.errors import InputError, MatcherError
from stereopipe.geometry import RectifiedGeometry
from stereopipe.matchers.base import MatchResult
from stereopipe.matchers.range import disparity_range

_DTYPES = {"float32": torch.float32, "fp32": torch.float32, "bfloat16": torch.bfloat16,
           "bf16": torch.bfloat16, "float16": torch.float16, "fp16": torch.float16}
#: the weights' metadata key that says how they search (``"adaptive"`` or ``"full"``, the default)
SEARCH_BINS_KEY = "search_bins"
#: the weights' metadata key with the window of their soft-argmin (an int, bins; absent: all bins)
REGRESSION_RADIUS_KEY = "regression_radius"
#: weights metadata key: how the matcher finishes the disparity ("cost": :mod:`stereopipe.matchers.subpixel`;
#: absent: "none"), set by ``scripts/ship_weights.py ship|record --subpixel`` with the record measured so
SUBPIXEL_KEY = "subpixel"
CONFIDENCE_DEFINITION = "softmax peak mass within +-{r} px of the most likely disparity"


def default_dtype(device: torch.device) -> torch.dtype:
    """The network's precision for ``dtype="auto"``: bfloat16 on a CPU with native bf16 arithmetic
    (oneDNN reports it: AVX512-BF16 or AMX), float32 on other CPUs and on CUDA (bf16 not measured there)."""
    if device.type == "cpu" and cpu_has_native_bf16():
        return torch.bfloat16
    return torch.float32


def as_rgb(image: np.ndarray, what: str) -> np.ndarray:
    """``image`` as H x W x 3 uint8 (grayscale replicated); :class:`InputError` otherwise."""
    if not isinstance(image, np.ndarray):
        raise InputError(f"{what} image: expected a numpy array, got {type(image).__name__}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] != 3:
        raise InputError(f"{what} image: expected H x W x 3 RGB or H x W grayscale, got shape {image.shape}")
    if image.dtype != np.uint8:
        raise InputError(f"{what} image: expected uint8, got {image.dtype}")
    if min(image.shape[:2]) < 8:
        raise InputError(f"{what} image: {image.shape[1]}x{image.shape[0]} is too small to match (< 8 px)")
    return image


def format_bytes(n: float) -> str:
    """``n`` bytes as a short human string (GiB, MiB or KiB)."""
    for unit, size in (("GiB", 2**30), ("MiB", 2**20)):
        if n >= size:
            return f"{n / size:.2f} {unit}"
    return f"{n / 1024:.1f} KiB"


def parse_subpixel(value: Any) -> str:
    """``"cost"`` or ``"none"`` (:data:`~stereopipe.matchers.subpixel.SUBPIXEL_METHODS`); MatcherError else."""
    from stereopipe.matchers.subpixel import SUBPIXEL_METHODS

    if value not in SUBPIXEL_METHODS:
        raise MatcherError(f"cfpnet: subpixel must be one of {', '.join(SUBPIXEL_METHODS)}, got {value!r}")
    return str(value)


def parse_regression_radius(value: Any) -> int | None:
    """The soft-argmin window (bins) an argument or the weights' metadata gives: an int >= 0, or None
    for all bins (from None or ``"full"``); MatcherError for anything else."""
    if value is None or value == "full":
        return None
    try:
        return check_regression_radius(value)
    except ValueError:
        raise MatcherError(f"cfpnet: regression_radius must be an integer >= 0 or 'full', got {value!r}") from None


def available_memory(device: torch.device) -> int:
    """Bytes free for the network: free GPU memory on CUDA, available RAM otherwise (Linux
    ``MemAvailable``; elsewhere the free physical pages)."""
    if device.type == "cuda":
        free, _total = torch.cuda.mem_get_info(device)
        return int(free)
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


class CFPNetMatcher:
    """Disparity from the CFP-Net network (see the module docstring for outputs and policies).

    Args:
        weights: a checkpoint path, a shipped weights name, or None for the shipped ``"default"``.
        model: an already-built network to use instead of loading ``weights`` (``model.config``
            must be set; ``model.metadata`` is used when present).
        device: ``"cpu"``, ``"cuda"``, ``"cuda:N"``.
        dtype: ``"float32"``, ``"bfloat16"``/``"float16"`` (autocast), or ``"auto"``: bfloat16 on a CPU
            with native bf16 arithmetic (AVX512-BF16 / AMX, :func:`default_dtype`), float32 elsewhere. On
            the 17 held-out scenes bf16 moved bad-2 by at most 0.05 points and EPE by at most 0.007 px per
            scene, at 11x the speed (``benchmarks/bf16_decision.py``, benchmarks/README.md); not yet
            measured on CUDA, where ``auto`` stays float32. The class defaults to float32 (exactly the
            network's own forward); the pipeline's configuration (``DisparityConfig.dtype``) to ``auto``.
        memory_limit_bytes: memory the network may use; default ``memory_fraction`` of what is free.
        on_memory: ``"downscale"`` or ``"refuse"`` when the estimate exceeds the limit.
        max_downscale: largest down-scaling factor accepted before refusing.
        confidence_radius: window half-width of the peak-mass confidence, pixels.
        outside_right: ``"keep"`` (estimate kept, confidence 0) or ``"drop"`` (NaN) for pixels whose
            match falls left of the right image (``x - d < 0``).
        range_downscale: when the requested ``max_disparity`` exceeds the network's range, match at
            the reduced scale that makes it fit (at most ``max_downscale``, with a warning); False
            (default): full size, and disparities beyond the network's range are not found.
        adaptive_bins: when a ``max_disparity`` below the network's range is requested (or, without
            one, the calibration states a bound, ``geometry.ndisp``), search only that range (rounded up
            to 32 disparities at the network's scale,
            :func:`cfpnet.model.search.search_bins`): the same weights with a shallower cost volume,
            faster in proportion. False: always the weights' full range. None (default): as the
            weights' metadata says (``metadata["search_bins"] == "adaptive"``, set by
            ``scripts/ship_weights.py ship --search-bins adaptive`` for weights whose validation record
            was measured so), else False.
        regression_radius: the soft-argmin over ``+-regression_radius`` bins around the most likely
            disparity (an int >= 0), or over all bins (``"full"``). None (default): as the weights'
            metadata says (``metadata["regression_radius"]``, set by ``scripts/ship_weights.py ship
            --regression-radius R`` for weights whose validation record was measured so), else full.
        subpixel: ``"cost"``: the network's disparity refined against the full-resolution matching cost
            (:func:`stereopipe.matchers.subpixel.refine_against_cost`: the cheapest of ``round(d)``
            and its two neighbours, plus a parabola's sub-pixel offset, where that minimum is clear);
            ``"none"``: the network's regression as is. None (default): as the weights' metadata says
            (``metadata["subpixel"]``, set by ``scripts/ship_weights.py ship|record --subpixel``), else "none".

    Raises:
        MatcherError: no trained weights (says how to get them), unusable checkpoint, bad device.
    """

    name = "cfpnet"

    def __init__(
        self,
        weights: str | os.PathLike[str] | None = None,
        *,
        model: torch.nn.Module | None = None,
        device: str | torch.device = "cpu",
        dtype: str = "float32",
        memory_limit_bytes: int | None = None,
        memory_fraction: float = 0.8,
        on_memory: str = "downscale",
        max_downscale: float = 4.0,
        confidence_radius: int = 2,
        outside_right: str = "keep",
        range_downscale: bool = False,
        adaptive_bins: bool | None = None,
        regression_radius: int | str | None = None,
        subpixel: str | None = None,
    ) -> None:
        if dtype not in (*_DTYPES, "auto"):
            raise MatcherError(f"cfpnet: dtype must be one of {sorted(_DTYPES)} or 'auto', got {dtype!r}")
        if outside_right not in ("keep", "drop"):
            raise MatcherError(f"cfpnet: outside_right must be 'keep' or 'drop', got {outside_right!r}")
        self.outside_right = outside_right
        self.range_downscale = bool(range_downscale)
        if on_memory not in ("downscale", "refuse"):
            raise MatcherError(f"cfpnet: on_memory must be 'downscale' or 'refuse', got {on_memory!r}")
        self.device = self._check_device(device)
        self.dtype = default_dtype(self.device) if dtype == "auto" else _DTYPES[dtype]
        self.memory_limit_bytes = memory_limit_bytes
        self.memory_fraction = memory_fraction
        self.on_memory = on_memory
        self.max_downscale = max(1.0, float(max_downscale))
        self.confidence_radius = int(confidence_radius)
        if model is None:
            model, self.weights = self._load(weights)
        else:
            self.weights = str(weights) if weights is not None else "<model given>"
        self.model = model.to(self.device).eval()
        self.config = getattr(model, "config", None)
        self.metadata: dict[str, Any] = dict(getattr(model, "metadata", None) or {})
        if self.config is None or not hasattr(self.config, "max_disparity"):
            raise MatcherError("cfpnet: the model has no config with a max_disparity")
        #: search only the requested range (see ``adaptive_bins``); the weights' metadata decides by default
        self.adaptive_bins = (self.metadata.get(SEARCH_BINS_KEY) == "adaptive" if adaptive_bins is None
                              else bool(adaptive_bins))
        #: the soft-argmin's window in bins, None for all (see ``regression_radius``)
        self.regression_radius = parse_regression_radius(
            self.metadata.get(REGRESSION_RADIUS_KEY) if regression_radius is None else regression_radius)
        #: whether the window was asked for (``regression_radius`` given) rather than taken from the metadata
        self.regression_radius_asked = regression_radius is not None
        #: how the disparity is finished (see ``subpixel``)
        self.subpixel = parse_subpixel(self.metadata.get(SUBPIXEL_KEY, "none") if subpixel is None else subpixel)
        norm = self.metadata.get("normalisation") or {}
        self.mean = tuple(norm.get("mean", IMAGENET_MEAN))
        self.std = tuple(norm.get("std", IMAGENET_STD))

    @staticmethod
    def _check_device(device: str | torch.device) -> torch.device:
        try:
            dev = torch.device(device)
        except (RuntimeError, TypeError) as exc:
            raise MatcherError(f"cfpnet: unknown device {device!r} (use 'cpu' or 'cuda')") from exc
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise MatcherError(f"cfpnet: device {device!r} requested but CUDA is not available here")
        if dev.type not in ("cpu", "cuda"):
            raise MatcherError(f"cfpnet: device {device!r} is not supported (use 'cpu' or 'cuda')")
        return dev

    @staticmethod
    def _load(weights: str | os.PathLike[str] | None) -> tuple[torch.nn.Module, str]:
        try:
            path = resolve_weights(weights)
            return load(path), str(path)
        except CFPNetError as exc:
            raise MatcherError(f"cfpnet: {exc}") from exc

    def __repr__(self) -> str:
        return f"CFPNetMatcher(weights={self.weights!r}, device='{self.device}', dtype={self.dtype})"

    # ------------------------------------------------------------------------------------- memory

    def memory_limit(self) -> int:
        """Bytes the network may use on its device."""
        if self.memory_limit_bytes is not None:
            return int(self.memory_limit_bytes)
        return int(available_memory(self.device) * self.memory_fraction)

    def plan_scale(self, h: int, w: int, bins: int | None = None) -> tuple[float, int, int, list[str]]:
        """``(factor, estimate_bytes, limit_bytes, warnings)`` for an h x w input (factor 1 = full size),
        searching ``bins`` disparities (default: the network's range).

        Raises:
            MatcherError: too large and ``on_memory="refuse"``, or no factor <= ``max_downscale`` fits.
        """
        limit = self.memory_limit()
        config = self.config if bins is None else narrowed_config(self.config, bins)
        est = estimate_memory(config, h, w, dtype=self.dtype)
        if est <= limit:
            return 1.0, est, limit, []
        msg = (f"cfpnet: the memory estimate for {w}x{h} is {format_bytes(est)}, over the limit of "
               f"{format_bytes(limit)} on {self.device}")
        if self.on_memory == "refuse":
            raise MatcherError(msg + " (on_memory='refuse'; use a smaller image, another device or "
                                     "--method sgm)")
        candidates = []
        factor = max(1.0, math.sqrt(est / limit))  # the estimate grows about with the area
        while factor < self.max_downscale:
            candidates.append(factor)
            factor *= 1.1
        for factor in [*candidates, self.max_downscale]:
            hs, ws = max(1, round(h / factor)), max(1, round(w / factor))
            small = estimate_memory(config, hs, ws, dtype=self.dtype)
            if small <= limit:
                return factor, small, limit, [
                    f"{msg}: input down-scaled by {factor:.2f} (to {round(w / factor)}x{round(h / factor)}, "
                    f"estimate {format_bytes(small)}) and disparity scaled back up; detail is lost"]
        raise MatcherError(msg + f"; even a down-scale by {self.max_downscale:g} does not fit "
                                 "(use a smaller image, another device or --method sgm)")

    # -------------------------------------------------------------------------------------- match

    @staticmethod
    def _stated_range(width: int, geometry: RectifiedGeometry | None) -> int | None:
        """Disparities (0 .. N - 1) the calibration says a scene needs (its ``ndisp``, sanitised as SGM
        sanitises it), or None when it says nothing."""
        ndisp = getattr(geometry, "ndisp", None)
        if ndisp is None:
            return None
        rng = disparity_range(width, geometry, ndisp=int(ndisp))
        return int(rng.min_disparity + rng.num_disparities)

    def _to_tensor(self, img: np.ndarray, factor: float) -> torch.Tensor:
        t = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).unsqueeze(0).float().div_(255.0)
        if factor > 1.0:
            size = (max(1, round(img.shape[0] / factor)), max(1, round(img.shape[1] / factor)))
            t = F.interpolate(t, size=size, mode="bilinear", align_corners=False, antialias=True)
        return normalise(t, self.mean, self.std).to(self.device)

    def _forward(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """B x 3 x H x W normalised pair -> (B x H x W disparity, B x H x W confidence or None).

        The model's own forward: ``model(left, right, return_confidence=True, confidence_radius=r)`` for
        a :class:`cfpnet.CFPNet` (any module whose forward takes ``confidence_radius``), with
        ``regression_radius=R`` when a window is set and the forward takes it; a module without
        ``confidence_radius`` is called with ``return_confidence=True`` if it takes that, else plainly.
        """
        autocast = self.dtype != torch.float32
        with torch.inference_mode(), torch.autocast(self.device.type, dtype=self.dtype, enabled=autocast):
            if _takes_keyword(self.model, "confidence_radius"):
                window = ({"regression_radius": self.regression_radius} if self.regression_radius is not None
                          and _takes_keyword(self.model, "regression_radius") else {})
                out = self.model(left, right, return_confidence=True, confidence_radius=self.confidence_radius,
                                 **window)
            elif _takes_keyword(self.model, "return_confidence"):
                out = self.model(left, right, return_confidence=True)
            else:
                out = self.model(left, right)
        if isinstance(out, (tuple, list)):
            return out[0].float(), out[1].float()
        return out.float(), None

    def match(
        self,
        left: np.ndarray,
        right: np.ndarray,
        geometry: RectifiedGeometry | None = None,
        max_disparity: int | None = None,
    ) -> MatchResult:
        """Disparity of ``left`` against ``right`` (see the module docstring)."""
        t0 = time.perf_counter()
        left, right = as_rgb(left, "left"), as_rgb(right, "right")
        if left.shape != right.shape:
            raise InputError(f"left and right images differ in size: {left.shape} vs {right.shape}")
        vertical = bool(geometry is not None and geometry.vertical)
        if vertical:
            left, right = left.transpose(1, 0, 2), right.transpose(1, 0, 2)
        h, w = left.shape[:2]
        net_max = int(self.config.max_disparity)
        needed = max_disparity if max_disparity is not None else self._stated_range(w, geometry)
        wanted = self.adaptive_bins and needed is not None
        factor, est, limit, warnings = self.plan_scale(h, w, search_bins(needed, net_max) if wanted else None)
        if self.device.type == "cpu" and self.dtype == torch.bfloat16 and not cpu_has_native_bf16():
            warnings.append("cfpnet: bfloat16 is emulated on this CPU (no AVX512-BF16 or AMX) and slower than "
                            "float32; --dtype auto chooses float32 here")
        if self.regression_radius is not None and not _takes_keyword(self.model, "regression_radius"):
            warnings.append(f"cfpnet: regression_radius={self.regression_radius} asked, but this model's forward "
                            "takes no regression_radius: its own regression is used")
        if (self.range_downscale and max_disparity is not None and max_disparity > net_max * factor
                and max_disparity / net_max <= self.max_downscale):
            factor = max_disparity / net_max
            warnings.append(f"cfpnet: the requested max disparity {max_disparity} px exceeds the network's "
                            f"range of {net_max} px: input down-scaled by {factor:.2f} so that it fits, "
                            "disparity scaled back up; detail is lost")
        reach = net_max * factor  # full-resolution pixels the network's range covers
        max_d = int(math.floor(reach)) if max_disparity is None else int(max_disparity)
        if max_d > reach:
            warnings.append(f"cfpnet: requested max disparity {max_d} px exceeds the network's range "
                            f"{reach:g} px; larger disparities cannot be found")
        bins = search_bins(min(max_d, needed) / factor, net_max) if wanted else net_max
        lt, rt = self._to_tensor(left, factor), self._to_tensor(right, factor)
        t1 = time.perf_counter()
        try:
            with narrowed_search(self.model, bins):
                disp_t, conf_t = self._forward(lt, rt)
            if self.device.type == "cuda":
                torch.cuda.synchronize(self.device)
        except (torch.cuda.OutOfMemoryError, MemoryError) as exc:
            raise MatcherError(f"cfpnet: out of memory on {self.device} for {w}x{h}: {exc}") from exc
        except RuntimeError as exc:
            raise MatcherError(f"cfpnet: the network failed on {self.device} for {w}x{h}: {exc}") from exc
        t2 = time.perf_counter()
        if disp_t.shape[-2:] != lt.shape[-2:]:
            raise MatcherError(f"cfpnet: network output {tuple(disp_t.shape)} does not match its input "
                               f"{tuple(lt.shape)}")
        if factor > 1.0:
            scale_x = w / lt.shape[-1]
            disp_t = _resize(disp_t, (h, w)) * scale_x
            if conf_t is not None:
                conf_t = _resize(conf_t, (h, w))
        disp = disp_t[0].cpu().numpy().astype(np.float32)
        t_sub = time.perf_counter()
        if self.subpixel == "cost":  # the last pixel from the full-resolution images (rows along the baseline)
            from stereopipe.matchers.subpixel import refine_against_cost

            disp = np.clip(refine_against_cost(disp, left, right), 0.0, float(max_d)).astype(np.float32)
        t_sub = time.perf_counter() - t_sub
        conf = np.ones_like(disp) if conf_t is None else conf_t[0].cpu().numpy().astype(np.float32)
        if conf_t is None:
            warnings.append("cfpnet: the network gave no probability volume; confidence is 1 on valid pixels")
        matchable = valid_disparity_mask(disp, max_d)
        valid = matchable if self.outside_right == "drop" else valid_disparity_mask(disp, max_d, inside_right=False)
        if geometry is not None and not geometry.passthrough:
            inside = roi_mask(geometry.roi1, disp.shape, transposed=vertical)
            valid &= inside
            matchable &= inside
        disp[~valid] = np.nan
        conf = np.where(matchable, np.clip(conf, 0.0, 1.0), 0.0).astype(np.float32)
        if vertical:
            disp, conf = np.ascontiguousarray(disp.T), np.ascontiguousarray(conf.T)
        t3 = time.perf_counter()
        info: dict[str, Any] = {
            "method": self.name,
            "weights": self.weights,
            "device": str(self.device),
            "dtype": str(self.dtype).replace("torch.", ""),
            "max_disparity": max_d,
            "network_max_disparity": net_max,
            "network_bins": bins,
            "regression_radius": self.regression_radius,
            "subpixel": self.subpixel,
            "scale_factor": factor,
            "memory_estimate_bytes": est,
            "memory_limit_bytes": limit,
            "confidence": CONFIDENCE_DEFINITION.format(r=self.confidence_radius) if conf_t is not None
            else "none (1 on valid pixels)",
            "valid_fraction": float(valid.mean()),
            "outside_right": self.outside_right,
            "time_s": t3 - t0,
            "timings": {"preprocess_s": t1 - t0, "network_s": t2 - t1, "postprocess_s": t3 - t2,
                        "subpixel_s": t_sub},
            "warnings": warnings,
        }
        if self.metadata.get("validation"):
            v = self.metadata["validation"]
            keys = ("metric", "cfpnet_mean", "sgm_mean", "scenes")
            info["weights_validation"] = {k: v.get(k) for k in keys}
        return MatchResult(disparity=disp, confidence=conf, info=info)


def _resize(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """B x H x W -> B x size bilinear."""
    return F.interpolate(x[:, None], size=size, mode="bilinear", align_corners=False)[:, 0]


def _takes_keyword(model: torch.nn.Module, name: str) -> bool:
    import inspect

    try:
        return name in inspect.signature(model.forward).parameters
    except (TypeError, ValueError):
        return False


def valid_disparity_mask(disp: np.ndarray, max_disparity: int, inside_right: bool = True) -> np.ndarray:
    """H x W bool: finite, in ``[0, max_disparity)`` and (``inside_right``) ``x - d >= 0``, the match
    inside the right image."""
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(disp) & (disp >= 0) & (disp < max_disparity)
        if inside_right:
            ok &= np.arange(disp.shape[1], dtype=np.float32)[None, :] - disp >= 0
        return ok


def roi_mask(roi: tuple[int, int, int, int], shape: tuple[int, int], transposed: bool = False) -> np.ndarray:
    """H x W bool, True inside the (x, y, w, h) rectangle; ``transposed`` for a transposed image."""
    x, y, rw, rh = (int(v) for v in roi)
    if transposed:
        x, y, rw, rh = y, x, rh, rw
    mask = np.zeros(shape, dtype=bool)
    if rw > 0 and rh > 0:
        mask[max(0, y):y + rh, max(0, x):x + rw] = True
    else:
        mask[:] = True
    return mask

