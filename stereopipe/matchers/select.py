"""Choosing a matcher by evidence, falling back to SGM, fusing and comparing the two.

- :func:`select_matcher` turns a :class:`~stereopipe.config.DisparityConfig` (``method`` sgm | cfpnet
  | auto | compare) into a matcher and the reason for the report, through one registry,
  :data:`MATCHER_BUILDERS`. ``auto`` takes CFP-Net only when (1) trained weights are present, (2) their
  own validation record (:class:`~stereopipe.matchers.validation_record.ValidationRecord`) says they
  beat SGM on its metric, and (3) the memory estimate at ``image_size`` fits; otherwise SGM.
  The CFP-Net it picks is wrapped in a :class:`FallbackMatcher`, so a failure at run time still
  gives an SGM result.
- :class:`FallbackMatcher` runs a primary matcher and, on ANY exception (no weights, memory over
  the limit, an error inside the network, a device error), runs the fallback instead, recording
  the warning and the error in ``MatchResult.info``.
- ``method: fusion``: :class:`~stereopipe.fusion.matcher.LearnedFusionMatcher`, the network and SGM
  combined per pixel by the learned fusion model (SGM if the network cannot run). ``auto`` takes it
  when the fusion model's validation record (made with the same network weights) says it beats both.
- :func:`fuse_results` / :class:`FusionMatcher`: the older confidence-threshold rule (``cfpnet`` with
  ``fusion: true``): where the network's confidence is low and SGM's is high, take SGM's value.
- :func:`compare_matchers` / :class:`CompareMatcher`: run both, keep both disparities, the map of
  pixels where they differ by more than 2 px, and their timings.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from stereopipe.config import DISPARITY_METHODS, DisparityConfig
from stereopipe.errors import MatcherError
from stereopipe.geometry import RectifiedGeometry
from stereopipe.matchers.base import Matcher
from stereopipe.matchers.sgm import SGMMatcher
from stereopipe.matchers.validation_record import ValidationRecord, ValidationRecordError
from stereopipe.results import Comparison, MatchResult

log = logging.getLogger(__name__)
METHODS = DISPARITY_METHODS
MatcherSource = Matcher | Callable[[], Matcher]


# ------------------------------------------------------------------------------------ evidence


def _record(metadata: Mapping[str, Any]) -> tuple[ValidationRecord | None, str]:
    try:
        record = ValidationRecord.from_metadata(metadata)
    except ValidationRecordError as exc:
        return None, f"the weights' validation record is unusable ({exc})"
    return record, "" if record is not None else "the weights carry no validation record against SGM"


def beats_sgm(metadata: Mapping[str, Any]) -> tuple[bool | None, str]:
    """Whether a checkpoint's validation record says it beats SGM: ``(verdict, explanation)``.

    ``verdict`` is None when there is no usable record. The record compares the mean of its
    ``metric`` over the same ``scenes`` for the weights (``cfpnet_mean``) and SGM (``sgm_mean``).
    """
    record, why = _record(metadata)
    if record is None:
        return None, why
    lower = record.lower_is_better
    text = (f"validation {record.metric} over {len(record.scenes)} scenes: CFP-Net {record.cfpnet_mean:.4g} "
            f"vs SGM {record.sgm_mean:.4g} ({'lower' if lower else 'higher'} is better)")
    return record.beats_sgm, text


def fusion_helps(metadata: Mapping[str, Any]) -> tuple[bool, str]:
    """Whether a checkpoint's validation record says fusion with SGM beats the network alone.

    Reads ``fusion_mean`` next to ``cfpnet_mean`` (same metric and scenes; written by
    scripts/ship_weights.py from ``stereopipe eval --fusion``). No such number: False.
    """
    record, why = _record(metadata)
    if record is None:
        return False, why
    if record.fusion_mean is None:
        return False, "no fusion result in the weights' validation record"
    return record.fusion_helps, (f"validation {record.metric}: fused {record.fusion_mean:.4g} vs network "
                                 f"alone {record.cfpnet_mean:.4g}")


# ------------------------------------------------------------------------------------ fallback


def _build(source: MatcherSource) -> Matcher:
    return source() if callable(source) and not hasattr(source, "match") else source  # type: ignore[return-value]


class FallbackMatcher:
    """Runs ``primary``; on any exception runs ``fallback`` and says so in ``info``.

    Args:
        primary: a matcher or a zero-argument factory (built on first use; a construction error,
            e.g. no weights, is remembered and every call falls back).
        fallback: a matcher or factory; its own errors propagate (e.g. a bad input image).
        name: the method name the report shows as requested ("auto").
        reason: why this combination was selected (copied into ``info["selection"]``).

    ``info`` of a fallen-back result: ``method`` (the fallback's name), ``requested``,
    ``fallback = {"from", "error_type", "error"}`` and the warning appended to ``warnings``.
    """

    def __init__(self, primary: MatcherSource, fallback: MatcherSource, name: str = "auto",
                 reason: str = "") -> None:
        self._primary_source = primary
        self._fallback_source = fallback
        self._primary: Matcher | None = None
        self._primary_error: BaseException | None = None
        self._fallback: Matcher | None = None
        self.name = name
        self.reason = reason

    @property
    def primary(self) -> Matcher | None:
        """The primary matcher (built on first access), or None if it cannot be built."""
        if self._primary is None and self._primary_error is None:
            try:
                self._primary = _build(self._primary_source)
            except Exception as exc:  # construction failure: remembered, every match falls back
                self._primary_error = exc
        return self._primary

    @property
    def fallback(self) -> Matcher:
        if self._fallback is None:
            self._fallback = _build(self._fallback_source)
        return self._fallback

    def __repr__(self) -> str:
        return f"FallbackMatcher({self._primary or self._primary_source!r} -> {self._fallback_source!r})"

    def match(
        self,
        left: np.ndarray,
        right: np.ndarray,
        geometry: RectifiedGeometry | None = None,
        max_disparity: int | None = None,
    ) -> MatchResult:
        """The primary's result, or the fallback's with the failure recorded (never the primary's crash)."""
        primary = self.primary
        error = self._primary_error
        primary_name = getattr(primary, "name", getattr(self._primary_source, "name", self.name))
        if primary is not None:
            try:
                result = primary.match(left, right, geometry, max_disparity)
                result.info.setdefault("method", primary.name)
                result.info["requested"] = self.name
                if self.reason:
                    result.info["selection"] = self.reason
                return result
            except Exception as exc:
                error = exc
        t0 = time.perf_counter()
        result = self.fallback.match(left, right, geometry, max_disparity)
        message = (f"{primary_name} failed ({type(error).__name__}: {error}); "
                   f"used {self.fallback.name} instead")
        log.warning(message)
        info = result.info
        info["method"] = self.fallback.name
        info["requested"] = self.name
        info["fallback"] = {"from": primary_name, "error_type": type(error).__name__, "error": str(error)}
        info.setdefault("time_s", time.perf_counter() - t0)
        info["warnings"] = [*info.get("warnings", []), message]
        if self.reason:
            info["selection"] = self.reason
        return result


class LazyMatcher:
    """A matcher built by ``factory`` on its first ``match`` (so that a construction error, e.g. no
    weights, surfaces where the caller handles match errors)."""

    def __init__(self, factory: Callable[[], Matcher], name: str) -> None:
        self.factory, self.name = factory, name
        self._matcher: Matcher | None = None

    def match(self, left: np.ndarray, right: np.ndarray, geometry: RectifiedGeometry | None = None,
              max_disparity: int | None = None) -> MatchResult:
        if self._matcher is None:
            self._matcher = self.factory()
        return self._matcher.match(left, right, geometry, max_disparity)


# --------------------------------------------------------------------------------------- fusion


def fuse_results(
    net: MatchResult,
    sgm: MatchResult,
    net_threshold: float = 0.5,
    sgm_threshold: float = 0.5,
    lr_consistent: np.ndarray | None = None,
) -> tuple[MatchResult, np.ndarray]:
    """Per pixel: SGM's value where the network is unsure and SGM is confident and consistent.

    A pixel takes SGM's disparity when the network's confidence is below ``net_threshold`` (or its
    disparity is invalid) AND SGM's disparity is valid with confidence >= ``sgm_threshold`` AND it is
    left-right consistent: ``lr_consistent`` (H x W bool) when given; otherwise SGM must have run
    with its left-right check (``info["lr_check"]``), whose agreement is part of SGM's confidence.

    Returns:
        ``(result, source)``: the fused :class:`MatchResult` (each pixel keeps its source's
        confidence) and an H x W uint8 map, 0 = network, 1 = SGM, 2 = neither valid.
    """
    if net.disparity.shape != sgm.disparity.shape:
        raise MatcherError(f"fusion: disparity shapes differ: {net.disparity.shape} vs {sgm.disparity.shape}")
    warnings: list[str] = []
    if lr_consistent is None:
        if not (sgm.info.get("lr_check") or sgm.info.get("wls")):
            raise MatcherError("fusion: SGM must run with lr_check=True (or give an lr_consistent mask)")
        lr_consistent = np.ones(sgm.disparity.shape, dtype=bool)
    net_ok = np.isfinite(net.disparity)
    sgm_ok = np.isfinite(sgm.disparity)
    with np.errstate(invalid="ignore"):
        take = (~net_ok | (np.nan_to_num(net.confidence) < net_threshold)) & sgm_ok \
            & (np.nan_to_num(sgm.confidence) >= sgm_threshold) & lr_consistent
    disp = np.where(take, sgm.disparity, net.disparity).astype(np.float32)
    conf = np.where(take, sgm.confidence, net.confidence).astype(np.float32)
    source = np.where(take, 1, np.where(net_ok, 0, 2)).astype(np.uint8)
    info = {
        **net.info,
        "method": "threshold-fusion",
        "fusion": {"net_threshold": net_threshold, "sgm_threshold": sgm_threshold,
                   "sgm_fraction": float(take.mean()), "network_fraction": float((source == 0).mean())},
        "sgm_info": {k: v for k, v in sgm.info.items() if k != "warnings"},
        "warnings": [*net.info.get("warnings", []), *sgm.info.get("warnings", []), *warnings],
    }
    return MatchResult(disparity=disp, confidence=conf, info=info), source


class FusionMatcher:
    """Runs the network and SGM and fuses them with :func:`fuse_results`; ``last_source`` keeps the map."""

    name = "threshold-fusion"

    def __init__(self, net: Matcher, sgm: Matcher, net_threshold: float = 0.5,
                 sgm_threshold: float = 0.5) -> None:
        self.net, self.sgm = net, sgm
        self.net_threshold, self.sgm_threshold = net_threshold, sgm_threshold
        self.last_source: np.ndarray | None = None

    def match(self, left: np.ndarray, right: np.ndarray, geometry: RectifiedGeometry | None = None,
              max_disparity: int | None = None) -> MatchResult:
        from stereopipe.matchers.sgm import SGMTooSmallError, sgm_part_of

        t0 = time.perf_counter()
        a = self.net.match(left, right, geometry, max_disparity)
        try:
            b = self.sgm.match(left, right, geometry, max_disparity)
        except SGMTooSmallError as exc:
            raise sgm_part_of("cfpnet", exc) from None  # the threshold fusion is --method cfpnet's
        result, self.last_source = fuse_results(a, b, self.net_threshold, self.sgm_threshold)
        result.info["time_s"] = time.perf_counter() - t0
        result.info["timings"] = {"cfpnet_s": a.info.get("time_s"), "sgm_s": b.info.get("time_s")}
        return result


# ------------------------------------------------------------------------------------ comparison


def disagreement(d_a: np.ndarray, d_b: np.ndarray, threshold: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """``(differs, both_valid)``: H x W bool maps; differs = both valid and |d_a - d_b| > threshold."""
    both = np.isfinite(d_a) & np.isfinite(d_b)
    with np.errstate(invalid="ignore"):
        return both & (np.abs(d_a - d_b) > threshold), both


def compare_matchers(
    a: Matcher,
    b: Matcher,
    left: np.ndarray,
    right: np.ndarray,
    geometry: RectifiedGeometry | None = None,
    max_disparity: int | None = None,
    threshold: float = 2.0,
) -> Comparison:
    """Run both matchers (a failure of either is recorded, not raised unless both fail)."""
    results: dict[str, MatchResult] = {}
    errors: dict[str, str] = {}
    timings: dict[str, float] = {}
    last_exc: Exception | None = None
    for m in (a, b):
        t0 = time.perf_counter()
        try:
            results[m.name] = m.match(left, right, geometry, max_disparity)
        except Exception as exc:
            errors[m.name] = f"{type(exc).__name__}: {exc}"
            last_exc = exc
        timings[m.name] = time.perf_counter() - t0
    if not results:
        raise MatcherError(f"compare: both matchers failed: {errors}") from last_exc
    differs = both = None
    if len(results) == 2:
        differs, both = disagreement(results[a.name].disparity, results[b.name].disparity, threshold)
    return Comparison(results, errors, differs, both, timings, threshold, (a.name, b.name))


class CompareMatcher:
    """A :class:`Matcher` for ``--method compare``: runs both matchers and returns the *primary* result with
    ``info["comparison"]`` = :meth:`Comparison.summary`; ``last`` keeps the full :class:`Comparison` (both
    disparities, the disagreement map) for the exporters.

    Args:
        a, b: the two matchers (CFP-Net and SGM).
        threshold: the disagreement threshold (px).
        primary: the name of the result to return (``a``'s, ``b``'s or ``"fusion"``); default ``a``; a
            failed one gives way to the other.
        fuse: ``fuse(left, right, result_a, result_b, geometry) -> MatchResult``, the learned fusion of the
            two results (no matcher runs again), added to the comparison's results as ``"fusion"``.
        reason: why ``primary`` was chosen (``info["comparison"]["primary_reason"]``).
    """

    name = "compare"

    def __init__(self, a: Matcher, b: Matcher, threshold: float = 2.0, primary: str | None = None,
                 fuse: Callable[..., MatchResult] | None = None, reason: str = "") -> None:
        self.a, self.b, self.threshold = a, b, threshold
        self.primary = primary or a.name
        self.fuse, self.reason = fuse, reason
        self.last: Comparison | None = None

    def match(self, left: np.ndarray, right: np.ndarray, geometry: RectifiedGeometry | None = None,
              max_disparity: int | None = None) -> MatchResult:
        self.last = compare_matchers(self.a, self.b, left, right, geometry, max_disparity, self.threshold)
        results = self.last.results
        if self.fuse is not None and len(results) == 2:
            try:
                results["fusion"] = self.fuse(left, right, results[self.a.name], results[self.b.name], geometry)
            except Exception as exc:  # the comparison stands without it
                self.last.errors["fusion"] = f"{type(exc).__name__}: {exc}"
        order = [self.primary, self.a.name, self.b.name]
        name = next(n for n in order if n in results)
        main = results[name]
        summary = {**self.last.summary(), "primary": name, "primary_reason": self.reason}
        info = {**main.info, "method": name, "requested": "compare", "comparison": summary}
        info["warnings"] = [*main.info.get("warnings", []),
                            *(f"compare: {n} failed: {e}" for n, e in self.last.errors.items())]
        if name != self.primary:
            info["warnings"].append(f"compare: the primary output is {name}, as {self.primary} failed")
        return MatchResult(disparity=main.disparity, confidence=main.confidence, info=info)


# ------------------------------------------------------------------------------------- selection


def _sgm(config: DisparityConfig, lr_check: bool | None = None, keep_layers: bool = False) -> SGMMatcher:
    params = config.sgm if lr_check is None else config.sgm.replace(lr_check=lr_check)
    return SGMMatcher(params, depth_range=config.depth_range, keep_layers=keep_layers)


def _cfpnet(config: DisparityConfig, **override: Any) -> Matcher:
    from stereopipe.matchers.cfpnet import CFPNetMatcher

    options = {**dataclasses.asdict(config.cfpnet), **override}
    return CFPNetMatcher(config.weights, device=config.device, dtype=config.dtype, **options)


def _with_fusion(config: DisparityConfig, net: Matcher) -> Matcher:
    """``net`` fused per pixel with SGM (run with its left-right check) when the config or the weights'
    validation record (:func:`fusion_helps`) says so."""
    use = config.fusion if config.fusion is not None else fusion_helps(getattr(net, "metadata", {}) or {})[0]
    return FusionMatcher(net, _sgm(config, lr_check=True)) if use else net


def _fused_cfpnet(config: DisparityConfig) -> Matcher:
    return _with_fusion(config, _cfpnet(config))


def _fusion_note(matcher: Matcher) -> str:
    return "; fused per pixel with SGM" if isinstance(matcher, FusionMatcher) else ""


def build_sgm(config: DisparityConfig, image_size: tuple[int, int] | None = None) -> tuple[Matcher, str]:
    """``method: sgm``."""
    return _sgm(config), "sgm: requested"


def build_compare(config: DisparityConfig, image_size: tuple[int, int] | None = None) -> tuple[Matcher, str]:
    """``method: compare``: CFP-Net (built on first use, so missing weights are recorded) and SGM; the
    primary output is what ``auto`` would choose by the same evidence (the learned fusion of the two
    results, the network or SGM)."""
    choice = _auto_choice(config, image_size)
    why = choice.reason
    if choice.net is not None:  # auto loaded the network for its decision: use it (down-scaling as needed)
        choice.net.on_memory = "downscale"  # type: ignore[attr-defined]
        net: Matcher = choice.net
    else:
        net = LazyMatcher(functools.partial(_cfpnet, config), "cfpnet")
    fuse = None
    if choice.method == "fusion":
        # only its SGM (with layers) and combine() are used: the comparison runs the two matchers once
        fuser = _learned_fusion(config, net)
        sgm: Matcher = fuser.sgm  # type: ignore[attr-defined]
        fuse = fuser.combine  # type: ignore[attr-defined]
    else:
        sgm = _sgm(config)
    primary = choice.method
    matcher = CompareMatcher(net, sgm, primary=primary, fuse=fuse, reason=why)
    return matcher, f"compare: runs CFP-Net and SGM; primary output {primary} (as auto: {why})"


def build_cfpnet(config: DisparityConfig, image_size: tuple[int, int] | None = None) -> tuple[Matcher, str]:
    """``method: cfpnet``: raises MatcherError when it cannot run, unless ``fallback`` is on (weights the
    user named must exist either way)."""
    _check_named_weights(config)
    if config.fallback:
        matcher = FallbackMatcher(functools.partial(_fused_cfpnet, config), functools.partial(_sgm, config),
                                  name="cfpnet", reason="cfpnet: requested")
        return matcher, "cfpnet: requested (SGM if it fails)"
    net = _fused_cfpnet(config)
    return net, "cfpnet: requested" + _fusion_note(net)


def _learned_fusion(config: DisparityConfig, net: Matcher | None = None) -> Matcher:
    from stereopipe.fusion.matcher import LearnedFusionMatcher

    return LearnedFusionMatcher(net if net is not None else _cfpnet(config), _sgm(config, keep_layers=True),
                                config.fusion_weights, dtype=_fusion_dtype(config), refine=config.fusion_refine)


def _fusion_dtype(config: DisparityConfig) -> str:
    """The fusion model's precision: float32 when the network's is asked to be, else as ``auto``."""
    return "float32" if config.dtype == "float32" else "auto"


def build_fusion(config: DisparityConfig, image_size: tuple[int, int] | None = None) -> tuple[Matcher, str]:
    """``method: fusion``: the learned fusion of CFP-Net and SGM (SGM if it fails, unless ``fallback``
    is false)."""
    _check_named_weights(config)
    if config.fallback is False:
        return _learned_fusion(config), "fusion: requested"
    matcher = FallbackMatcher(functools.partial(_learned_fusion, config), functools.partial(_sgm, config),
                              name="fusion", reason="fusion: requested")
    return matcher, "fusion: requested (SGM if it fails)"


def _check_named_weights(config: DisparityConfig) -> None:
    """MatcherError (naming the option) when weights the user named are missing or unreadable: an input
    error, which no fallback to SGM should hide (the shipped defaults may still be absent)."""
    from cfpnet.errors import CFPNetError
    from cfpnet.hub import resolve_weights, weights_metadata
    from stereopipe.fusion.weights import read_fusion_metadata

    if config.weights is not None:
        try:
            resolve_weights(config.weights)
            weights_metadata(config.weights)  # the header only: a file that is no checkpoint says so here
        except CFPNetError as exc:
            raise MatcherError(f"--weights: {str(exc).split('. ')[0]}") from None
    if config.fusion_weights is not None:
        try:
            read_fusion_metadata(config.fusion_weights)
        except MatcherError as exc:
            raise MatcherError(f"--fusion-weights: {exc}") from None


def fusion_evidence(config: DisparityConfig, network_path: Any) -> tuple[ValidationRecord | None, str]:
    """The learned fusion model's validation record when it applies to the network weights at
    ``network_path`` (the record was made with them: the same tensors, ``network_tensors_sha256``, or the
    same file, ``network_sha256``), else ``(None, why)``."""
    from stereopipe.fusion.weights import SHIPPED, read_fusion_metadata
    from stereopipe.hashing import file_sha256, tensors_sha256

    path = config.fusion_weights or SHIPPED
    try:
        meta = read_fusion_metadata(path)
    except MatcherError as exc:
        return None, str(exc)
    tensors, made_with = meta.get("network_tensors_sha256"), meta.get("network_sha256")
    same = ((tensors is not None and tensors == tensors_sha256(network_path))
            or (made_with is not None and made_with == file_sha256(network_path)))
    if not same:
        return None, f"the fusion model {Path(path).name} was validated with other network weights"
    record, why = _record(meta)
    return record, why


def _percent(fraction: float) -> str:
    return f"{100 * fraction:.2f} %"


@dataclasses.dataclass
class AutoChoice:
    """What ``auto`` chooses: ``method`` ("fusion", "cfpnet" or "sgm"), the ``reason`` (report.json's
    words) and the network it loaded to decide (its memory check), when it did."""

    method: str
    reason: str
    net: Matcher | None = None


def _auto_fusion(config: DisparityConfig, path: Any, image_size: tuple[int, int] | None) -> AutoChoice | None:
    """``auto``'s first choice: the learned fusion when its record says it beats SGM and the network
    alone, and the network fits in memory; None otherwise."""
    record, _ = fusion_evidence(config, path)
    if record is None or record.fusion_mean is None or not (record.fusion_beats_sgm and record.fusion_helps):
        return None
    try:
        net = _cfpnet(config, on_memory="refuse")
        if image_size is not None:
            net.plan_scale(int(image_size[1]), int(image_size[0]))  # type: ignore[attr-defined]
    except MatcherError:
        return None
    fmt = _percent if record.metric.startswith(("bad", "d1")) else (lambda v: f"{v:.4g}")
    evidence = (f"validation {record.metric} over {len(record.scenes)} held-out scenes: fusion "
                f"{fmt(record.fusion_mean)} vs SGM {fmt(record.sgm_mean)} vs CFP-Net alone {fmt(record.cfpnet_mean)}")
    return AutoChoice("fusion", f"fusion: the learned fusion of CFP-Net and SGM beats both ({evidence})", net)


def _auto_choice(config: DisparityConfig, image_size: tuple[int, int] | None = None) -> AutoChoice:
    """``auto``'s decision (:func:`build_auto`), shared with ``compare``'s choice of its primary output."""
    from cfpnet.errors import CFPNetError
    from cfpnet.hub import resolve_weights, weights_metadata
    from stereopipe.matchers.cfpnet import format_bytes

    weights = config.weights
    _check_named_weights(config)
    try:
        path = resolve_weights(weights)
    except CFPNetError:
        return AutoChoice("sgm", "sgm: no trained CFP-Net weights are available (train them with `stereopipe "
                                 "train` and pass --weights FILE)")
    fused = _auto_fusion(config, path, image_size)
    if fused is not None:
        return fused
    try:
        verdict, evidence = beats_sgm(weights_metadata(path))
    except CFPNetError as exc:
        if weights is not None:
            raise MatcherError(f"--weights: the CFP-Net weights {path} cannot be read ({exc})") from None
        return AutoChoice("sgm", f"sgm: the CFP-Net weights {path} cannot be read ({exc})")
    if not verdict:
        why = "do not beat SGM" if verdict is False else "cannot be compared with SGM"
        return AutoChoice("sgm", f"sgm: the CFP-Net weights {path.name} {why}: {evidence}")
    try:
        net = _cfpnet(config, on_memory="refuse")
    except MatcherError as exc:
        return AutoChoice("sgm", f"sgm: CFP-Net cannot run ({exc})")
    memory = "memory checked at run time"
    if image_size is not None:
        w, h = image_size
        try:
            _, est, limit, _ = net.plan_scale(int(h), int(w))  # type: ignore[attr-defined]
        except MatcherError as exc:
            return AutoChoice("sgm", f"sgm: {exc}")
        if est is not None:
            memory = f"memory estimate {format_bytes(est)} fits the {format_bytes(limit)} limit"
    return AutoChoice("cfpnet", f"cfpnet: weights {path.name} beat SGM ({evidence}); {memory}", net)


def build_auto(config: DisparityConfig, image_size: tuple[int, int] | None = None) -> tuple[Matcher, str]:
    """``method: auto``: the learned fusion when its record says it beats SGM and the network alone,
    else CFP-Net when its weights beat SGM and fit in memory (SGM if either fails), else SGM."""
    choice = _auto_choice(config, image_size)
    if choice.method == "sgm":
        return _sgm(config), choice.reason
    if choice.method == "fusion":
        matcher = FallbackMatcher(functools.partial(_learned_fusion, config, choice.net),
                                  functools.partial(_sgm, config), name="auto", reason=choice.reason)
        return matcher, choice.reason
    net = _with_fusion(config, choice.net)
    reason = choice.reason + _fusion_note(net)
    return FallbackMatcher(net, functools.partial(_sgm, config), name="auto", reason=reason), reason


MatcherBuilder = Callable[[DisparityConfig, tuple[int, int] | None], tuple[Matcher, str]]

#: ``DisparityConfig.method`` -> builder of ``(matcher, reason)``: the one place methods are defined.
MATCHER_BUILDERS: dict[str, MatcherBuilder] = {
    "sgm": build_sgm,
    "cfpnet": build_cfpnet,
    "fusion": build_fusion,
    "auto": build_auto,
    "compare": build_compare,
}


def select_matcher(
    config: DisparityConfig | str = "auto", *, image_size: tuple[int, int] | None = None
) -> tuple[Matcher, str]:
    """``(matcher, reason)`` for a disparity config (or a method name with default options).

    Args:
        config: the disparity stage's configuration; ``method`` picks the builder in
            :data:`MATCHER_BUILDERS`, the other fields (weights, device, fusion, fallback, ``sgm`` and
            ``cfpnet`` options) shape the matcher. ``fusion`` None = on exactly when the weights'
            validation record shows that it helps; ``fallback`` None = on for ``auto`` only.
        image_size: (width, height) of the rectified images, for ``auto``'s memory check (skipped when
            None; the :class:`FallbackMatcher` still catches a refusal at run time).

    Raises:
        ConfigError: unknown method. MatcherError: ``cfpnet`` without fallback cannot run.
    """
    if isinstance(config, str):
        config = DisparityConfig(method=config)
    return MATCHER_BUILDERS[config.method](config, image_size)
