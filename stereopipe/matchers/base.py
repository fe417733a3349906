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
    """Runs a :class:`Matcher` on the frame's rectified images; fills disparity and confidence."""

    name = "disparity"

    def __init__(self, matcher: Matcher, max_disparity: int | None = None) -> None:
        self.matcher = matcher
        self.max_disparity = max_disparity

    def run(self, frame: StereoFrame) -> StereoFrame:
        left = frame.rectified_left if frame.rectified_left is not None else frame.left
        right = frame.rectified_right if frame.rectified_right is not None else frame.right
        if left.shape != right.shape:
            raise InputError(f"left and right images differ in size: {left.shape} vs {right.shape}")
        result = self.matcher.match(left, right, frame.geometry, self.max_disparity)
        frame.disparity = result.disparity
        frame.confidence = result.confidence
        frame.info["disparity"] = {"method": self.matcher.name, **result.info}
        return frame

    def __repr__(self) -> str:
        return f"DisparityStage({self.matcher!r})"
