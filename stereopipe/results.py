"""What the disparity matchers return: :class:`MatchResult` and, in compare mode, :class:`Comparison`.

Plain records (numpy only), so that :class:`~stereopipe.frame.StereoFrame` can hold them without
importing the matchers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class MatchResult:
    """What a matcher returns.

    Attributes:
        disparity: H x W float32 disparity of the left image in pixels (x_right = x_left - d),
            NaN where invalid. Never fixed point.
        confidence: H x W float32 in [0, 1] (1 = most reliable), NaN or 0 where invalid.
        info: facts for the report (method, parameters, disparity range, timing breakdown, ...).
        layers: auxiliary H x W maps for later stages (e.g. SGM's raw and right-view disparities, which
            the fusion stage reads); never written to the report.
    """

    disparity: np.ndarray
    confidence: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)
    layers: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class Comparison:
    """Two matchers on one pair.

    Attributes:
        results: matcher name -> :class:`MatchResult` (absent if it failed).
        errors: matcher name -> error message for those that failed.
        differs: H x W bool, True where both are valid and ``|d_a - d_b| > threshold`` px.
        both_valid: H x W bool.
        timings: matcher name -> seconds.
        threshold: the disagreement threshold in pixels.
        names: the two matchers' names, in the order they ran.
    """

    results: dict[str, MatchResult]
    errors: dict[str, str]
    differs: np.ndarray | None
    both_valid: np.ndarray | None
    timings: dict[str, float]
    threshold: float = 2.0
    names: tuple[str, str] = ("a", "b")

    def summary(self) -> dict[str, Any]:
        """JSON-serialisable facts for the report."""
        out: dict[str, Any] = {"matchers": list(self.names), "timings_s": dict(self.timings),
                               "threshold_px": self.threshold, "errors": dict(self.errors)}
        for name, r in self.results.items():
            out[f"{name}_valid_fraction"] = float(np.isfinite(r.disparity).mean())
        if self.differs is not None and self.both_valid is not None:
            nb = int(self.both_valid.sum())
            out["both_valid_fraction"] = float(self.both_valid.mean())
            out["differ_fraction_of_both_valid"] = float(self.differs.sum() / nb) if nb else float("nan")
            a, b = (self.results[n].disparity for n in self.names)
            diff = np.abs(a - b)[self.both_valid]
            out["median_abs_difference_px"] = float(np.median(diff)) if nb else float("nan")
        return out
