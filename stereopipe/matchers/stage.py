"""`DisparityStage`: the pipeline stage that runs a matcher on the frame's rectified pair.

Rigs in either order are handled here, once for every matcher: for a mirrored rig
(:attr:`~stereopipe.geometry.RectifiedGeometry.mirrored`, the first camera on the right or below) both
images are mirrored along the baseline, matched with the first as reference against
:meth:`~stereopipe.geometry.RectifiedGeometry.as_matched`, and the disparity and confidence mirrored
back: positive disparities in the first camera's pixels, ``x2 = x1 + d`` (``y2 = y1 + d``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from stereopipe import sanity
from stereopipe.config import DisparityConfig
from stereopipe.errors import ConfigError, InputError
from stereopipe.frame import StereoFrame
from stereopipe.matchers.base import Matcher
from stereopipe.matchers.range import disparity_range
from stereopipe.matchers.select import select_matcher
from stereopipe.results import Comparison, MatchResult
from stereopipe.stage import Stage


def _mirror(a: np.ndarray | None, axis: int) -> np.ndarray | None:
    return None if a is None else np.ascontiguousarray(np.flip(a, axis))


def _mirror_result(r: MatchResult, axis: int) -> MatchResult:
    return dataclasses.replace(r, disparity=_mirror(r.disparity, axis), confidence=_mirror(r.confidence, axis))


def _mirror_comparison(c: Comparison, axis: int) -> Comparison:
    return dataclasses.replace(
        c, results={k: _mirror_result(v, axis) for k, v in c.results.items()},
        differs=_mirror(c.differs, axis), both_valid=_mirror(c.both_valid, axis),
    )  # fmt: skip


def _window(info: dict) -> tuple[float, float] | None:
    """The searched disparity window ``(min, max)`` a matcher's info states, if it does."""
    if "num_disparities" in info:
        lo = float(info.get("min_disparity", 0))
        return lo, lo + float(info["num_disparities"]) - 1
    if "max_disparity" in info:
        return 0.0, float(info["max_disparity"])
    return None


class DisparityStage(Stage):
    """Runs a :class:`Matcher` on the frame's rectified images; fills disparity and confidence.

    Args:
        matcher: the matcher to run.
        max_disparity: search bound in pixels (None: the matcher derives it).
        depth_range: ``(z_min, z_max)`` in metres; when the matcher has no depth range of its own and
            no ``max_disparity`` is given, the bound is derived from it and the frame's geometry.
        reason: why this matcher was chosen (goes into the report).

    In compare mode (a matcher with a ``last`` :class:`~stereopipe.results.Comparison`) the stage
    also sets ``frame.comparison``.
    """

    name = "disparity"

    def __init__(
        self,
        matcher: Matcher,
        max_disparity: int | None = None,
        depth_range: tuple[float, float] | None = None,
        reason: str | None = None,
    ) -> None:
        self.matcher = matcher
        self.max_disparity = max_disparity
        self.depth_range = depth_range
        self.reason = reason

    @classmethod
    def from_config(cls, config: DisparityConfig) -> DisparityStage:
        """The stage for a :class:`~stereopipe.config.DisparityConfig` (matcher chosen by
        :func:`~stereopipe.matchers.select.select_matcher`, its reason kept for the report)."""
        matcher, reason = select_matcher(config)
        return cls(matcher, max_disparity=config.max_disparity, depth_range=config.depth_range, reason=reason)

    def _bound(self, frame: StereoFrame, width: int) -> int | None:
        if self.max_disparity is not None or self.depth_range is None or frame.geometry is None:
            return self.max_disparity
        if getattr(self.matcher, "depth_range", None) is not None:
            return None
        rng = disparity_range(width, frame.geometry, None, self.depth_range)
        for w in rng.warnings:
            frame.warn(w)
        if rng.max_disparity < 0:  # only SGM searches below 0 px (it takes the depth range itself)
            raise ConfigError(
                f"the depth range {list(self.depth_range)} maps to disparities {rng.min_disparity} .. "
                f"{rng.max_disparity} px on this rig (doffs {frame.geometry.doffs:.4g} px), all below 0 px, "
                f"where only SGM searches: use --method sgm, or a nearer range")
        return rng.max_disparity + 1

    def run(self, frame: StereoFrame) -> StereoFrame:
        left = frame.rectified_left if frame.rectified_left is not None else frame.left
        right = frame.rectified_right if frame.rectified_right is not None else frame.right
        if not (isinstance(left, np.ndarray) and isinstance(right, np.ndarray)):
            raise InputError("the disparity stage needs both a left and a right image (numpy arrays), got "
                             f"{type(left).__name__} and {type(right).__name__}")
        if left.shape != right.shape:
            raise InputError(f"left and right images differ in size: {left.shape} vs {right.shape}")
        geometry = frame.geometry
        vertical = geometry is not None and geometry.vertical
        bound = self._bound(frame, left.shape[0] if vertical else left.shape[1])
        mirrored = geometry is not None and geometry.mirrored
        axis = 0 if vertical else 1  # the image axis along the baseline
        if mirrored:
            assert geometry is not None
            result = self.matcher.match(_mirror(left, axis), _mirror(right, axis), geometry.as_matched(), bound)
            result = _mirror_result(result, axis)
        else:
            result = self.matcher.match(left, right, geometry, bound)
        frame.disparity = result.disparity
        frame.confidence = result.confidence
        info = dict(result.info)
        info.setdefault("method", getattr(self.matcher, "name", type(self.matcher).__name__))
        if self.reason is not None:
            info.setdefault("reason", self.reason)
        info["mirrored"] = bool(mirrored)
        if geometry is not None:
            info["first_camera"] = geometry.first_camera
        for w in info.get("warnings", []) or []:
            if w not in frame.warnings:
                frame.warn(str(w))
        self._check(frame, info)
        last = getattr(self.matcher, "last", None)  # compare mode keeps both results
        if not isinstance(last, Comparison):
            last = None
        elif mirrored:
            last = _mirror_comparison(last, axis)
        frame.comparison = last
        frame.info["disparity"] = info
        return frame

    @staticmethod
    def _check(frame: StereoFrame, info: dict) -> None:
        """Measured and filled fractions into ``info``; warnings for few matches and disparities at the
        search limits (:mod:`stereopipe.sanity`)."""
        d = frame.disparity
        assert d is not None
        valid = float(np.isfinite(d).mean()) if d.size else 0.0
        measured = float(min(info.get("measured_fraction", valid), valid))
        info["valid_fraction"] = valid
        info["measured_fraction"] = measured
        info["filled_fraction"] = max(valid - measured, 0.0)
        warnings = sanity.density_warnings(measured, info["filled_fraction"])
        window = _window(info)
        if window is not None:
            conf = frame.confidence
            matched = None if conf is None or info["filled_fraction"] == 0 else np.nan_to_num(conf) > 0
            warnings += sanity.search_limit_warnings(d, *window, measured=matched)
        for w in warnings:
            frame.warn(w)
        info["warnings"] = [*(info.get("warnings") or []), *warnings]

    def __repr__(self) -> str:
        return f"DisparityStage({self.matcher!r})"
