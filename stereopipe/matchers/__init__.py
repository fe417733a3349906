"""Disparity matchers behind one interface, the stage that runs one, and a factory by name.

>>> matcher = make_matcher("sgm", mode="sgbm_3way", lr_check=True)
>>> result = matcher.match(left_rgb, right_rgb, geometry)        # doctest: +SKIP

The methods and how each is built are :data:`stereopipe.matchers.select.MATCHER_BUILDERS`.
"""

from __future__ import annotations

from typing import Any

from stereopipe.config import DisparityConfig, SGMParams
from stereopipe.matchers.base import Matcher, MatchResult
from stereopipe.matchers.range import DisparityRange, disparity_range
from stereopipe.matchers.select import MATCHER_BUILDERS, select_matcher
from stereopipe.matchers.sgm import SGMMatcher
from stereopipe.matchers.stage import DisparityStage


def make_matcher(name: str, **options: Any) -> Matcher:
    """The matcher called ``name`` ("sgm", "cfpnet", "fusion", "auto", "compare") with ``options``.

    ``options`` are fields of :class:`~stereopipe.config.DisparityConfig` and, flat, of the named
    matcher's own options (``make_matcher("sgm", mode="hh4")``). A plain ``cfpnet`` is not fused with
    SGM unless ``fusion=True``.

    Raises:
        ConfigError: unknown name, or an option the matcher does not take (named with the known ones).
    """
    if name.lower() == "cfpnet":
        options.setdefault("fusion", False)
    config = DisparityConfig.from_dict({"method": name, **options}, where=f"matcher {name!r}")
    return select_matcher(config)[0]


__all__ = [
    "MATCHER_BUILDERS",
    "DisparityRange",
    "DisparityStage",
    "MatchResult",
    "Matcher",
    "SGMMatcher",
    "SGMParams",
    "disparity_range",
    "make_matcher",
    "select_matcher",
]
