"""State-dict names of foreign layouts, translated to the module tree of :class:`~cfpnet.model.CFPNet`.

Two layouts other than the current one exist, each with one mapping function:

- :func:`from_previous_key`: the project's own layout before the network was built from named parts
  (flat ``feature_extraction.layer{0..3}``, ``layer{i}_after``, ``layer1_final``, ``dilate{i}``,
  ``branch{i}``, ``concat_dilate_pool``, ``lastconv``; top-level ``dres0..5``, ``conv{1,2}_1``,
  ``deconv{3..6}_{1,2}``, ``classif{1,2}``, ``deconv1``, ``deconv2``, ``classify``). The first shipped
  weights and every checkpoint saved before that change use it.
- :func:`from_authors_key`: the authors' DataParallel checkpoints: the previous layout with a
  ``module.`` prefix and the dilated branches named ``feature_extraction.dilat{i}``.

A name a function does not know is returned unchanged (the loader then reports it as unexpected).
"""

from __future__ import annotations

import re
from collections.abc import Iterable

_PATHS = {"1": "path_a", "2": "path_b"}
_DECONV_TARGET = {"3": "up16", "4": "up8", "5": "up4", "6": "unused"}
_ENCODER = {"0": "stem", "1": "refine", "2": "down8", "3": "down16", "4": "down32"}

# (pattern on the previous name, replacement); the first match wins
_PREVIOUS: list[tuple[re.Pattern[str], str]] = [
    (re.compile(r"^feature_extraction\.layer0\."), "feature_extraction.backbone.stem."),
    (re.compile(r"^feature_extraction\.layer([123])\."), r"feature_extraction.backbone.stage\1.blocks."),
    (re.compile(r"^feature_extraction\.layer([123])_after\."), r"feature_extraction.backbone.stage\1.shortcut."),
    (re.compile(r"^feature_extraction\.layer1_final\."), "feature_extraction.backbone.skip."),
    (re.compile(r"^feature_extraction\.concat_dilate_pool\."), "feature_extraction.pyramid.fuse."),
    (re.compile(r"^feature_extraction\.lastconv\."), "feature_extraction.head."),
    (re.compile(r"^dres5\."), "aggregation.fusion."),
    (re.compile(r"^deconv1\."), "aggregation.upsample.to_half."),
    (re.compile(r"^deconv2\."), "aggregation.upsample.to_full."),
    (re.compile(r"^classify\."), "aggregation.upsample.classify."),
]
_LEVEL = re.compile(r"^feature_extraction\.(dilate|branch)(\d+)\.")
_ENCODER_KEY = re.compile(r"^dres([0-4])\.")
_PATH_KEY = re.compile(r"^(?:conv([12])_1|deconv([3-6])_([12])|classif([12]))\.")
_AUTHORS_DILATED = re.compile(r"^feature_extraction\.dilat(\d+)\.")


def from_previous_key(key: str) -> str:
    """The current name of a tensor named ``key`` in the project's previous flat layout."""
    for pattern, repl in _PREVIOUS:
        if pattern.match(key):
            return pattern.sub(repl, key, count=1)
    m = _LEVEL.match(key)
    if m:
        branch = "dilated" if m.group(1) == "dilate" else "pooled"
        return f"feature_extraction.pyramid.levels.{int(m.group(2)) - 1}.{branch}." + key[m.end():]
    m = _ENCODER_KEY.match(key)
    if m:
        return f"aggregation.encoder.{_ENCODER[m.group(1)]}." + key[m.end():]
    m = _PATH_KEY.match(key)
    if m:
        lateral, k, which_deconv, which_classif = m.groups()
        if lateral:
            part, which = "lateral", lateral
        elif k:
            part, which = _DECONV_TARGET[k], which_deconv
        else:
            part, which = "classif", which_classif
        return f"aggregation.{_PATHS[which]}.{part}." + key[m.end():]
    return key


def from_authors_key(key: str) -> str:
    """The current name of a tensor named ``key`` in the authors' checkpoints (``module.`` prefix
    optional)."""
    key = _AUTHORS_DILATED.sub(r"feature_extraction.dilate\1.", key.removeprefix("module."), count=1)
    return from_previous_key(key)


_CURRENT_ROOTS = ("feature_extraction.backbone.", "feature_extraction.pyramid.", "feature_extraction.head.",
                  "aggregation.")


def detect_layout(keys: Iterable[str]) -> str:
    """``"current"``, ``"previous"`` or ``"authors"``: the layout a set of state-dict names is in.

    Authors': any ``module.`` prefix or ``dilat{i}`` name; previous: any name outside the current roots
    that :func:`from_previous_key` renames; otherwise current.
    """
    keys = list(keys)
    if any(k.startswith("module.") or _AUTHORS_DILATED.match(k) for k in keys):
        return "authors"
    if any(not k.startswith(_CURRENT_ROOTS) and from_previous_key(k) != k for k in keys):
        return "previous"
    return "current"


KEY_MAPS = {"current": lambda k: k, "previous": from_previous_key, "authors": from_authors_key}
