"""The matcher interface shared by SGM and CFP-Net (the stage that runs one is in ``stage.py``)."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from stereopipe.geometry import RectifiedGeometry
from stereopipe.results import MatchResult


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


__all__ = ["MatchResult", "Matcher"]
