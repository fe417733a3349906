"""`DisparityStage`: the pipeline stage that runs a matcher on the frame's rectified pair."""

from __future__ import annotations

from stereopipe.config import DisparityConfig
from stereopipe.errors import InputError
from stereopipe.frame import StereoFrame
from stereopipe.matchers.base import Matcher
from stereopipe.matchers.range import disparity_range
from stereopipe.matchers.select import select_matcher
from stereopipe.results import Comparison
from stereopipe.stage import Stage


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
        last = getattr(self.matcher, "last", None)  # compare mode keeps both results
        frame.comparison = last if isinstance(last, Comparison) else None
        frame.info["disparity"] = info
        return frame

    def __repr__(self) -> str:
        return f"DisparityStage({self.matcher!r})"
