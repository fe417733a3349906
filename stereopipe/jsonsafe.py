"""Strict JSON for reports: numpy values become Python ones, NaN and infinities become ``null``."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np


def jsonable(obj: Any) -> Any:
    """``obj`` with dict keys as strings, numpy arrays and scalars as Python values, non-finite floats as
    None and anything else unknown as its ``str``; the result passes ``json.dumps(..., allow_nan=False)``.

    >>> jsonable({"a": np.float32("nan"), 1: (np.int64(2), float("inf"))})
    {'a': None, '1': [2, None]}
    """
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return str(obj)


def to_json(data: Any) -> str:
    """Strict JSON text of :func:`jsonable` ``(data)``, indented, with a final newline."""
    return json.dumps(jsonable(data), indent=2, allow_nan=False) + "\n"
