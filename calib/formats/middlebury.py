"""Middlebury (2014 / MiddEval3) and ETH3D ``calib.txt``: rectified pairs, baseline in millimetres.

The file is ``key=value`` lines::

    cam0=[999.421 0 294.182; 0 999.421 252.932; 0 0 1]
    cam1=[999.421 0 326.96; 0 999.421 252.932; 0 0 1]
    doffs=32.778
    baseline=193.001
    width=741
    height=497
    ndisp=70
    ...

White space around brackets, ``;`` and ``=`` and at line starts is accepted (some copies are
re-spaced). ``doffs`` is cx1 - cx0 in pixels; ``cam1`` keeps its own cx. Z = baseline * f / (d + doffs).
``ndisp`` is kept as the file gives it, even when it makes no sense (ETH3D writes the image width);
callers sanitise it. The other keys (``isint``, ``vmin``, ``vmax``, ``dyavg``, ``dymax``) go to ``extra``.
"""

from __future__ import annotations

import re
import warnings as _warnings
from decimal import Decimal

import numpy as np

from calib.errors import CalibrationError
from calib.formats._common import ReadOptions, as_array, rectified_rig, size_or_error
from calib.model import StereoCalibration

_LINE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*=\s*(.*?)\s*$")
_DOFFS_TOL = 0.01  # px: tolerance between doffs and cx1 - cx0 before a warning


def _warn(message: str) -> None:
    _warnings.warn(message, UserWarning, stacklevel=3)


def sniff(text: str) -> bool:
    """True when the text looks like a Middlebury/ETH3D calib.txt (``cam0=[...]`` and ``cam1=[...]``)."""
    return bool(re.search(r"^\s*cam0\s*=\s*\[", text, re.M) and re.search(r"^\s*cam1\s*=\s*\[", text, re.M))


def parse_fields(text: str, path: str) -> dict[str, str]:
    """The ``key=value`` pairs of the file (values as stripped strings)."""
    fields: dict[str, str] = {}
    first_line: dict[str, int] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        m = _LINE.match(line)
        if not m:
            raise CalibrationError(f"line {n}: expected key=value, got {line.strip()!r:.60}", path)
        key = m.group(1)
        if key in first_line:  # which one holds is a guess: e.g. two baselines give two depth scales
            raise CalibrationError(f"line {n}: {key!r} is given twice (first on line {first_line[key]})", path)
        first_line[key] = n
        fields[key] = m.group(2)
    return fields


def _matrix(fields: dict[str, str], key: str, path: str) -> np.ndarray:
    raw = fields.get(key)
    if raw is None:
        raise CalibrationError("missing", path, key)
    body = raw.strip()
    if not (body.startswith("[") and body.endswith("]")):
        raise CalibrationError(f"expected [a b c; d e f; g h i], got {raw!r:.60}", path, key)
    rows = [r.split() for r in body[1:-1].split(";")]
    if len(rows) != 3 or any(len(r) != 3 for r in rows):
        raise CalibrationError(f"expected a 3x3 matrix (3 rows of 3 numbers), got {raw!r:.60}", path, key)
    try:
        values = [[float(v) for v in r] for r in rows]
    except ValueError as exc:
        raise CalibrationError(f"expected numbers, got {raw!r:.60}", path, key) from exc
    return as_array(values, path, key, (3, 3))


def _number(fields: dict[str, str], key: str, path: str, required: bool = False) -> float | None:
    raw = fields.get(key)
    if raw is None:
        if required:
            raise CalibrationError("missing", path, key)
        return None
    try:
        value = float(raw)
    except ValueError as exc:
        raise CalibrationError(f"expected a number, got {raw!r:.60}", path, key) from exc
    if not np.isfinite(value):
        raise CalibrationError("is NaN or infinite", path, key)
    return value


def parse_values(text: str, path: str) -> dict[str, float | np.ndarray]:
    """Every field of the file: ``[a b c; d e f; g h i]`` values as 3x3 float arrays, the others as floats.

    Raises:
        CalibrationError: a line is not ``key=value``, a matrix is not 3x3 numbers or a value is not a
            finite number.
    """
    fields = parse_fields(text, path)
    return {
        key: _matrix(fields, key, path) if raw.startswith("[") else _number(fields, key, path)
        for key, raw in fields.items()
    }


def read(path: str, text: str, options: ReadOptions) -> StereoCalibration:
    """Parse a Middlebury/ETH3D calib.txt; the baseline (mm) is stored in metres."""
    fields = parse_fields(text, path)
    K1 = _matrix(fields, "cam0", path)
    K2 = _matrix(fields, "cam1", path)
    baseline_mm = _number(fields, "baseline", path, required=True)
    assert baseline_mm is not None
    # mm -> m on the decimal text (exact), so 176.252 mm becomes the double nearest 0.176252 m
    baseline_m = float(Decimal(fields["baseline"].strip()) / 1000)
    width = _number(fields, "width", path)
    height = _number(fields, "height", path)
    file_size = (width, height) if width is not None and height is not None else None
    size = size_or_error(file_size, options, path)
    extra: dict = {}
    warnings: list[str] = []
    doffs = _number(fields, "doffs", path)
    cx_diff = float(K2[0, 2] - K1[0, 2])
    if doffs is not None:
        extra["doffs"] = doffs
        if abs(doffs - cx_diff) > _DOFFS_TOL:
            warnings.append(f"doffs={doffs} differs from cx1 - cx0 = {cx_diff:.6g}; cam1's cx is used")
    ndisp = _number(fields, "ndisp", path)
    for key in ("isint", "vmin", "vmax", "dyavg", "dymax"):
        v = _number(fields, key, path)
        if v is not None:
            extra[key] = v
    for key, v in fields.items():
        if key not in {"cam0", "cam1", "doffs", "baseline", "width", "height", "ndisp", *extra}:
            extra[key] = v
    if warnings:
        extra["warnings"] = warnings
        for message in warnings:  # shown on stderr by the CLI, like every warning of a run
            _warn(f"{path}: {message}")
    return rectified_rig(
        K1,
        K2,
        baseline_m,
        size,
        path,
        "baseline",
        source_units="mm",
        ndisp=int(round(ndisp)) if ndisp is not None else None,
        extra=extra,
    )
