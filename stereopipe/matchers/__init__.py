"""Disparity matchers behind one interface, and a factory that builds them by name.

>>> matcher = make_matcher("sgm", mode="sgbm_3way", lr_check=True)
>>> result = matcher.match(left_rgb, right_rgb, geometry)        # doctest: +SKIP
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from typing import Any

from stereopipe.errors import ConfigError
from stereopipe.matchers.base import DisparityStage, Matcher, MatchResult
from stereopipe.matchers.range import DisparityRange, disparity_range
from stereopipe.matchers.sgm import SGMMatcher

#: Matcher names and where their class lives ("module:attribute", imported on first use so that a
#: matcher with heavy dependencies costs nothing until it is asked for).
MATCHERS: dict[str, str] = {
    "sgm": "stereopipe.matchers.sgm:SGMMatcher",
    "cfpnet": "stereopipe.matchers.cfpnet:CFPNetMatcher",
}


def register_matcher(name: str, target: str | Callable[..., Matcher]) -> None:
    """Make ``make_matcher(name)`` build ``target`` (a class/callable or a "module:attribute" string)."""
    MATCHERS[name] = target  # type: ignore[assignment]


def _resolve(name: str) -> Callable[..., Matcher]:
    if name not in MATCHERS:
        raise ConfigError(f"unknown matcher {name!r}; known: {', '.join(sorted(MATCHERS))}")
    target = MATCHERS[name]
    if not isinstance(target, str):
        return target
    module, _, attr = target.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"matcher {name!r} is not available ({target}: {exc})") from exc


def make_matcher(name: str, **options: Any) -> Matcher:
    """Build the matcher called ``name`` ("sgm", "cfpnet", ...) with keyword ``options``.

    Raises:
        ConfigError: unknown name, or an option the matcher does not take.
    """
    factory = _resolve(name.lower())
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        params = {}
    if params and not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        unknown = sorted(set(options) - set(params))
        if unknown:
            raise ConfigError(
                f"matcher {name!r} has no option(s) {', '.join(unknown)}; it takes: {', '.join(params)}"
            )
    return factory(**options)


__all__ = [
    "MATCHERS",
    "DisparityRange",
    "DisparityStage",
    "MatchResult",
    "Matcher",
    "SGMMatcher",
    "disparity_range",
    "make_matcher",
    "register_matcher",
]
