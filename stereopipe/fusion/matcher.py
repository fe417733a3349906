"""``--method fusion``: the network and SGM, combined per pixel by the learned fusion model.

:class:`LearnedFusionMatcher` runs CFP-Net and SGM (with its raw and left-right layers) on the pair,
computes the evidence of :mod:`stereopipe.fusion.features`, and lets :class:`FusionModel` choose a
candidate per pixel, correct it by a sub-pixel residual and give the probability that the result is
within ``confidence_px`` of the truth (``MatchResult.confidence``); an image-guided weighted median
(:mod:`stereopipe.fusion.refine`, ``refine="wmf"``, the default) then cleans the fused map. Beyond the
network's own search range only SGM can be right, and the model has learned to take it there, so the
output covers the whole range the calibration or ``--depth-range`` asks for.

``info["fusion"]`` has the shares of pixels taken from each matcher, the model's file and its
validation; ``info["timings"]`` the network, SGM, feature, model and refinement times.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from stereopipe.config import DEFAULT_FUSION_REFINE
from stereopipe.errors import MatcherError
from stereopipe.fusion.features import Candidates, fusion_features
from stereopipe.fusion.model import FusedEnsemble
from stereopipe.fusion.refine import REFINE_BEFORE_FIELD, REFINE_METHODS, refine_fused
from stereopipe.fusion.weights import SHIPPED, load_fusion_file
from stereopipe.geometry import RectifiedGeometry
from stereopipe.matchers.base import Matcher
from stereopipe.matchers.sgm import SGMMatcher
from stereopipe.results import MatchResult

#: the largest features array (bytes) a fusion matcher keeps between pairs to refill (384x1248: 58 MB)
KEEP_FEATURES_BYTES = 256 * 2**20
#: Advised cloud threshold on the fusion's confidence when the weights' metadata gives none.
CLOUD_MIN_CONFIDENCE = 0.5
#: SGM options added after fusion records began to store ``sgm_params``, with the behaviour SGM had
#: before each existed: a record that lacks one was made with that value.
SGM_BEFORE_FIELDS: dict[str, Any] = {"photometric": "raw"}
#: the fusion metadata key with the network's soft-argmin window the model was trained on (an int, bins,
#: or "full"); a model that lacks it was trained on the expectation over all bins
NETWORK_REGRESSION_KEY = "network_regression_radius"


def _prepared(model: Any, dtype: str) -> Any:
    """``model`` in channels-last memory and the precision ``dtype`` names ("auto": as the network's)."""
    import torch

    from stereopipe.matchers.cfpnet import default_dtype

    if dtype not in ("auto", "float32", "bfloat16"):
        raise MatcherError(f"fusion: dtype must be auto, float32 or bfloat16, got {dtype!r}")
    chosen = default_dtype(torch.device("cpu")) if dtype == "auto" else getattr(torch, dtype)
    return model.to(dtype=chosen, memory_format=torch.channels_last)


def default_candidate_matchers(weights: str | Path | None = None) -> tuple[Matcher, SGMMatcher]:
    """The two matchers the shipped fusion model was trained on: the shipped CFP-Net (``dtype="auto"``,
    its regression as is, ``subpixel="none"``: the fusion reads the network's own estimate and refines it
    itself; ``weights`` for another network, e.g. a candidate whose fusion model is being measured) and
    the default SGM, keeping its layers."""
    from stereopipe.matchers.cfpnet import CFPNetMatcher

    net = CFPNetMatcher(None if weights is None else str(weights), dtype="auto", subpixel="none")
    return net, SGMMatcher(keep_layers=True)


class BackgroundCall:
    """``fn(*args)`` started in a thread named ``name``; :meth:`result` waits for it and returns its value
    (or raises its exception), any number of times. ``seconds``: how long ``fn`` ran."""

    def __init__(self, fn: Callable[..., Any], *args: Any, name: str = "stereopipe-background") -> None:
        self._value: Any = None
        self._error: BaseException | None = None
        self.seconds = 0.0
        self._thread = threading.Thread(target=self._run, args=(fn, args), name=name)
        self._thread.start()

    def _run(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
        t0 = time.perf_counter()
        try:
            self._value = fn(*args)
        except BaseException as exc:  # handed to the caller
            self._error = exc
        self.seconds = time.perf_counter() - t0

    def result(self) -> Any:
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._value


def run_candidates(net: Matcher, sgm: Matcher, left: np.ndarray, right: np.ndarray,
                   geometry: RectifiedGeometry | None = None, max_disparity: int | None = None
                   ) -> tuple[MatchResult, MatchResult, dict[str, float]]:
    """Both candidates of a pair, as the fusion uses them: SGM first (it fixes the search window), then
    the network over the same window. Returns ``(network, sgm, {"sgm_s", "cfpnet_s"})``."""
    t0 = time.perf_counter()
    b = sgm.match(left, right, geometry, max_disparity)
    t1 = time.perf_counter()
    a = net.match(left, right, geometry, int(b.info["min_disparity"]) + int(b.info["num_disparities"]))
    return a, b, {"sgm_s": t1 - t0, "cfpnet_s": time.perf_counter() - t1}


def model_input(features: np.ndarray, dtype: Any, out: Any | None = None) -> Any:
    """C x H x W float32 features as the models' input: 1 x C x H x W ``dtype`` in channels-last memory.

    ``out``: a tensor of that shape, dtype and layout to fill and return instead of a new one (one pass
    over the features instead of two, and no new pages; the matcher keeps one per thread)."""
    import torch

    src = torch.from_numpy(np.ascontiguousarray(features))[None]
    fits = (out is not None and tuple(out.shape) == tuple(src.shape) and out.dtype == dtype
            and out.is_contiguous(memory_format=torch.channels_last))
    x = out if fits else torch.empty(src.shape, dtype=dtype, memory_format=torch.channels_last)
    return x.copy_(src)


def apply_fusion(model: Any, features: Any, net: np.ndarray, sgm: np.ndarray,
                 bounds: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the model on C x H x W ``features`` (numpy, or a :func:`model_input` tensor):
    ``(disparity, confidence, takes_network)`` (H x W).

    ``disparity`` is the chosen candidate plus the residual, clipped to ``bounds`` (px). The model runs
    in its parameters' dtype (the matcher casts it to bfloat16 on CPUs with native bf16).
    """
    import torch

    dtype = next(model.parameters()).dtype
    x = features if isinstance(features, torch.Tensor) else model_input(features, dtype)
    with torch.inference_mode():  # channels-last: oneDNN's fast layout for these convolutions (~1.8x)
        select, residual, conf = (t.float() for t in model(x))
    take = select[0, 0].contiguous().numpy() > 0
    disp = np.where(take, net, sgm) + residual[0, 0].contiguous().numpy()
    disp = np.clip(disp, bounds[0], bounds[1]).astype(np.float32)
    return disp, torch.sigmoid(conf[0, 0]).contiguous().numpy().astype(np.float32), take


def fuse(model: Any, gate: Any | None, features: Any, cand: Candidates,
         bounds: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fusion of one pair: ``model`` chooses between the network and SGM (:func:`apply_fusion` on the
    first ``in_channels`` feature channels); where it takes SGM, a ``gate`` (None: none) chooses between
    SGM and SGM at half resolution (``cand.coarse``; all channels) and gives the residual and confidence.
    ``features``: C x H x W float32 numpy, or their :func:`model_input` tensor.

    Returns:
        ``(disparity, confidence, choice)`` H x W; ``choice`` uint8: 0 network, 1 SGM, 2 SGM at half
        resolution.
    """
    if gate is not None and cand.coarse is None:
        raise MatcherError("fusion: the gate needs the third candidate (SGM at half resolution)")
    import torch

    x = features if isinstance(features, torch.Tensor) else model_input(features, next(model.parameters()).dtype)
    disp, conf, take = apply_fusion(model, x[:, : model.config.in_channels], cand.net, cand.sgm, bounds)
    choice = np.where(take, 0, 1).astype(np.uint8)
    if gate is not None:
        d_gate, c_gate, take_coarse = apply_fusion(gate, x, cand.coarse, cand.sgm, bounds)
        disp, conf = np.where(take, disp, d_gate), np.where(take, conf, c_gate)
        choice[~take & take_coarse] = 2
    return disp, conf, choice


class LearnedFusionMatcher:
    """Network + SGM + fusion model behind the :class:`~stereopipe.matchers.base.Matcher` interface.

    Args:
        net: the network matcher (a :class:`~stereopipe.matchers.cfpnet.CFPNetMatcher`).
        sgm: an :class:`SGMMatcher`; ``keep_layers`` is switched on.
            The network's soft-argmin window (``regression_radius``) is set to the one the model was
            trained on (metadata ``network_regression_radius``; all bins for models without it), and its
            sub-pixel refinement is switched off (``subpixel="none"``), so that the model reads the
            candidate it learned from, whatever the weights' own default.
        weights: the fusion model file (default: the shipped one).
        dtype: the model's precision: ``"float32"``, ``"bfloat16"`` or ``"auto"`` (bfloat16 on CPUs with
            native bf16 arithmetic, as the network's ``auto``; 3x faster, benchmarks/README.md).
        refine: ``"wmf"`` (default): the image-guided weighted median of :mod:`stereopipe.fusion.refine`
            on the fused map; ``"wmf-confident"``: the same, but only the pixels the model is confident of
            vote; ``"none"``: the model's output as is. The confidence stays the model's.
    """

    name = "fusion"

    def __init__(self, net: Matcher, sgm: SGMMatcher, weights: str | Path | None = None,
                 dtype: str = "auto", refine: str = DEFAULT_FUSION_REFINE) -> None:
        if refine not in REFINE_METHODS:
            raise MatcherError(f"fusion: refine must be one of {', '.join(REFINE_METHODS)}, got {refine!r}")
        self.refine = refine
        self.net, self.sgm = net, sgm
        self.sgm.keep_layers = True
        self.weights = Path(weights) if weights is not None else SHIPPED
        self.model, gate, self.metadata = load_fusion_file(self.weights)
        #: per thread, the last features array, refilled for a pair of the same size (no new pages)
        self._buffers = threading.local()
        #: what the run says about the network's window when it was asked for another one
        self._window_warning: str | None = None
        if hasattr(self.net, "regression_radius"):
            from stereopipe.matchers.cfpnet import parse_regression_radius

            trained = parse_regression_radius(self.metadata.get(NETWORK_REGRESSION_KEY))
            asked = self.net.regression_radius
            if getattr(self.net, "regression_radius_asked", False) and asked != trained:
                self._window_warning = (
                    f"fusion: the network's soft-argmin window was asked as {_window(asked)}; the fusion model "
                    f"was trained on {_window(trained)} and runs its network so")
            self.net.regression_radius = trained
        if hasattr(self.net, "subpixel"):  # the model was trained on the network's unrefined estimate
            self.net.subpixel = "none"
        self.model = _prepared(FusedEnsemble.from_model(self.model), dtype)
        #: the file's gate (stereopipe.fusion.weights): SGM or SGM at half resolution where the model takes SGM
        self.gate = None if gate is None else _prepared(FusedEnsemble.from_model(gate), dtype)
        #: the point cloud's advised threshold (``PointCloudStage(min_confidence="auto")``)
        self.cloud_min_confidence = float(self.metadata.get("cloud_min_confidence", CLOUD_MIN_CONFIDENCE))

    def __repr__(self) -> str:
        return (f"LearnedFusionMatcher({self.net!r}, {self.sgm!r}, weights={self.weights.name!r}, "
                f"refine={self.refine!r})")

    def match(
        self,
        left: np.ndarray,
        right: np.ndarray,
        geometry: RectifiedGeometry | None = None,
        max_disparity: int | None = None,
    ) -> MatchResult:
        """Fused disparity (H x W float32 px, NaN where neither matcher has one) and its confidence
        (H x W float32, the probability of an error within ``confidence_px``)."""
        from stereopipe.matchers.sgm import SGMTooSmallError, sgm_part_of

        t0 = time.perf_counter()
        try:
            a, b, timings = run_candidates(self.net, self.sgm, left, right, geometry, max_disparity)
        except SGMTooSmallError as exc:
            raise sgm_part_of("fusion", exc) from None
        result = self.combine(left, right, a, b, geometry)
        result.info["timings"] = {**timings, **result.info["timings"]}
        result.info["time_s"] = time.perf_counter() - t0
        return result

    def combine(self, left: np.ndarray, right: np.ndarray, a: MatchResult, b: MatchResult,
                geometry: RectifiedGeometry | None = None) -> MatchResult:
        """Fuse the network's result ``a`` and SGM's ``b`` (with its layers) on the same pair (what
        :meth:`match` does after running both; ``compare`` calls it on the results it already has)."""
        if "raw" not in b.layers:
            raise MatcherError("fusion: the SGM result has no layers (run SGMMatcher with keep_layers=True)")
        t2 = time.perf_counter()
        lo, ndisp = int(b.info["min_disparity"]), int(b.info["num_disparities"])
        vertical = bool(geometry is not None and geometry.vertical)
        l_img, r_img = np.asarray(left), np.asarray(right)
        if vertical:  # the features run along rows: transpose everything, then back
            l_img, r_img = np.swapaxes(l_img, 0, 1), np.swapaxes(r_img, 0, 1)
            a, b = _transposed(a), _transposed(b)
        coarse_job = None
        if self.gate is not None:  # SGM at half resolution, the gate's candidate, beside the other features
            from stereopipe.fusion.coarse import coarse_sgm

            coarse_job = BackgroundCall(coarse_sgm, self.sgm, l_img, r_img, lo + ndisp, name="stereopipe-coarse-sgm")
        buffer = getattr(self._buffers, "features", None)
        feats, cand = fusion_features(l_img, r_img, a, b, lo + ndisp, None if coarse_job is None else coarse_job.result,
                                      out=buffer)
        coarse = None if coarse_job is None else coarse_job.result()
        t3 = time.perf_counter()
        x = model_input(feats, next(self.model.parameters()).dtype, getattr(self._buffers, "model_input", None))
        # the next pair of this size (and thread) fills both again; very large ones are not kept alive
        keep = feats.nbytes <= KEEP_FEATURES_BYTES
        self._buffers.features, self._buffers.model_input = (feats, x) if keep else (None, None)
        disp, conf, choice = fuse(self.model, self.gate, x, cand, (float(lo), float(lo + ndisp)))
        none = ~(cand.net_valid | cand.sgm_valid)
        disp[none] = np.nan
        conf[none] = 0.0
        t4 = time.perf_counter()
        if vertical:
            disp, conf, choice = (np.ascontiguousarray(x.T) for x in (disp, conf, choice))
            a, b = _transposed(a), _transposed(b)
        take = choice == 0
        disp = refine_fused(disp, left, conf, self.refine)
        t5 = time.perf_counter()
        net_reach = a.info.get("network_max_disparity", 0) * a.info.get("scale_factor", 1.0)
        warnings = [w for w in a.info.get("warnings", []) if "exceeds the network's range" not in w]
        notes = []
        trained_sgm = self.metadata.get("sgm_params")
        sgm_params = getattr(self.sgm, "params", None)
        if isinstance(trained_sgm, dict) and sgm_params is not None:
            now = dataclasses.asdict(sgm_params)
            trained_sgm = {**SGM_BEFORE_FIELDS, **trained_sgm}
            changed = sorted(k for k, v in trained_sgm.items() if k in now and now[k] != v)
            if changed:  # the model reads SGM's outputs: its validation record does not cover these
                warnings.append("the fusion model was trained on SGM with other settings ("
                                + ", ".join(f"{k}={now[k]!r}, trained with {trained_sgm[k]!r}" for k in changed)
                                + "); its validation record does not apply to this run")
        if self._window_warning is not None:
            warnings.append(self._window_warning)
        recorded = self.metadata.get("refine", REFINE_BEFORE_FIELD)
        if isinstance(self.metadata.get("validation"), dict) and recorded != self.refine:
            warnings.append(f"the fusion model's validation record was measured with refine={recorded!r}; "
                            f"this run uses refine={self.refine!r}, so the record does not apply to it")
        if lo + ndisp > net_reach:
            notes.append(f"the network searches up to {net_reach:g} px; beyond it the fusion takes SGM, "
                         f"whose search covers {lo}-{lo + ndisp} px")
        valid = np.isfinite(disp)
        info: dict[str, Any] = {
            "method": self.name,
            "min_disparity": lo,
            "num_disparities": ndisp,
            "max_disparity": lo + ndisp,
            "valid_fraction": float(valid.mean()),
            "confidence": (f"probability that the disparity is within {self.model.config.confidence_px:g} px of "
                           "the truth, from the fusion model"),
            "cloud_min_confidence": self.cloud_min_confidence,
            "fusion": {
                "weights": str(self.weights),
                "refine": self.refine,
                "gate": self.gate is not None,
                "network_fraction": float((take & valid).mean()),
                "sgm_fraction": float(((choice == 1) & valid).mean()),
                **({"coarse_sgm_fraction": float(((choice == 2) & valid).mean())} if coarse is not None else {}),
                "notes": notes,
                "validation": _validation_summary(self.metadata),
            },
            "network_info": {k: v for k, v in a.info.items() if k != "warnings"},
            "sgm_info": {k: v for k, v in b.info.items() if k != "warnings"},
            "time_s": t5 - t2,
            # the third candidate runs in a thread while the other features are computed: its own time,
            # and the features' wall time including any wait for it
            "timings": {**({"coarse_sgm_s": coarse_job.seconds} if coarse_job is not None else {}),
                        "features_s": t3 - t2, "model_s": t4 - t3, "refine_s": t5 - t4},
            "warnings": [*warnings, *b.info.get("warnings", [])],
        }
        layers = {"network": a.disparity, "sgm": b.disparity, "takes_network": take}
        if coarse is not None:  # the third candidate as SGM at half resolution gave it (NaN: none)
            layers["coarse_sgm"] = np.ascontiguousarray(coarse[0].T) if vertical else coarse[0]
        return MatchResult(disparity=disp, confidence=conf, info=info, layers=layers)


def _window(radius: int | None) -> str:
    return "all bins" if radius is None else f"+-{radius} bins"


def _validation_summary(meta: dict[str, Any]) -> dict[str, Any] | None:
    v = meta.get("validation")
    if not isinstance(v, dict):
        return None
    return {k: v.get(k) for k in ("metric", "fusion_mean", "sgm_mean", "cfpnet_mean") if k in v}


def _transposed(r: MatchResult) -> MatchResult:
    return MatchResult(np.ascontiguousarray(r.disparity.T), np.ascontiguousarray(r.confidence.T), r.info,
                       {k: np.ascontiguousarray(v.T) for k, v in r.layers.items()})
