"""The matcher interface shared by SGM and CFP-Net, and the stage that runs a matcher."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from stereopipe.errors import InputError
from stereopipe.frame import StereoFrame
from stereopipe.rectify.geometry import RectifiedGeometry
from stereopipe.stage import Stage


@dataclass
class MatchResult:
    """What a matcher returns.

    Attributes:
        disparity: H x W float32 disparity of the left image in pixels (x_right = x_left - d),
            NaN where invalid. Never fixed point.
        confidence: H x W float32 in [0, 1] (1 = most reliable), NaN or 0 where invalid.
        info: facts for the report (method, parameters, disparity range, timing breakdown, ...).
    """

    disparity: np.ndarray
    confidence: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


class Matcher(Protocol):
    """A disparity matcher on a rectified pair."""

    name: str

    def match(
        self,
        left: np.ndarray,
        right: np.ndarray,
        geometry: RectifiedGeometry | None = None,
        max_disparity: int | None = None,
    ) -> MatchResult:
        """Disparity of ``left`` (H x W x 3 uint8 RGB, rectified) against ``right`` (same shape).

        ``max_disparity`` bounds the search (pixels); None lets the matcher derive it from the
        geometry or its own defaults.
        """
        ...


class DisparityStage(Stage):
    """Runs a :class:`Matcher` on the frame's rectified images; fills disparity and confidence.

    Args:
        matcher: the matcher to run.
        max_disparity: search bound in pixels (None: the matcher derives it).
        depth_range: ``(z_min, z_max)`` in metres; when the matcher has no depth range of its own and
            no ``max_disparity`` is given, the bound is derived from it and the frame's geometry.
        reason: why this matcher was chosen (goes into the report).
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

    def _bound(self, frame: StereoFrame, width: int) -> int | None:
        if self.max_disparity is not None or self.depth_range is None or frame.geometry is None:
            return self.max_disparity
        if getattr(self.matcher, "depth_range", None) is not None:
            return None
        from stereopipe.matchers.range import disparity_range

        rng = disparity_range(width, frame.geometry, None, self.depth_range)
        for w in rng.warnings:
            frame.warn(w)
        return rng.max_disparity + 1

    def run(self, frame: StereoFrame) -> StereoFrame:
        left = frame.rectified_left if frame.rectified_left is not None else frame.left
        right = frame.rectified_right if frame.rectified_right is not None else frame.right
        if left.shape != right.shape:
            raise InputError(f"left and right images differ in size: {left.shape} vs {right.shape}")
        vertical = frame.geometry is not None and frame.geometry.vertical
        bound = self._bound(frame, left.shape[0] if vertical else left.shape[1])
        result = self.matcher.match(left, right, frame.geometry, bound)
        frame.disparity = result.disparity
        frame.confidence = result.confidence
        info = dict(result.info)
        info.setdefault("method", getattr(self.matcher, "name", type(self.matcher).__name__))
        if self.reason is not None:
            info.setdefault("reason", self.reason)
        for w in info.get("warnings", []) or []:
            if w not in frame.warnings:
                frame.warn(str(w))
        comparison = getattr(self.matcher, "last", None)  # compare mode keeps both results
        if comparison is not None and hasattr(comparison, "results"):
            frame.extras["comparison"] = comparison
        gt = frame.extras.get("gt_disparity")
        if gt is not None:
            info["metrics"] = self._metrics(result.disparity, gt, comparison)
        frame.info["disparity"] = info
        return frame

    @staticmethod
    def _metrics(disparity: np.ndarray, gt: np.ndarray, comparison: Any) -> dict[str, Any]:
        """Metrics of the result (and of each compared matcher) against ground truth."""
        from cfpnet.metrics import compute_metrics

        if gt.shape != disparity.shape:
            raise InputError(f"ground truth is {gt.shape[1]}x{gt.shape[0]} but the disparity is "
                             f"{disparity.shape[1]}x{disparity.shape[0]}")
        if comparison is not None and getattr(comparison, "results", None):
            return {name: compute_metrics(r.disparity, gt) for name, r in comparison.results.items()}
        return compute_metrics(disparity, gt)

    def __repr__(self) -> str:
        return f"DisparityStage({self.matcher!r})"
