"""Length units of calibration files and their conversion to metres."""

from __future__ import annotations

from calib.errors import CalibrationError

#: metres per unit, for the unit names readers and ``--units`` accept.
METRES_PER_UNIT: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "um": 1e-6,
    "in": 0.0254,
    "ft": 0.3048,
}

#: the unit of a board-based calibration whose square size is unknown (no metric scale).
SQUARES = "squares"


def metres_per_unit(units: str, path: str | None = None, field: str = "units") -> float:
    """Metres in one ``units`` (``"m"``, ``"mm"``, ...); raise :class:`CalibrationError` if unknown.

    ``"squares"`` has no metric size and is rejected here; callers treat it separately.
    """
    key = str(units).strip().lower()
    aliases = {
        "meter": "m",
        "meters": "m",
        "metre": "m",
        "metres": "m",
        "millimeters": "mm",
        "millimetres": "mm",
        "centimeters": "cm",
        "centimetres": "cm",
        "inch": "in",
        "inches": "in",
    }
    key = aliases.get(key, key)
    if key not in METRES_PER_UNIT:
        raise CalibrationError(
            f"unknown length unit {units!r}; expected one of {', '.join(METRES_PER_UNIT)}", path, field
        )
    return METRES_PER_UNIT[key]


def normalize_units(units: str, path: str | None = None, field: str = "units") -> str:
    """The canonical spelling of ``units`` (``"metres"`` -> ``"m"``); ``"squares"`` passes through."""
    if str(units).strip().lower() == SQUARES:
        return SQUARES
    factor = metres_per_unit(units, path, field)
    return next(k for k, v in METRES_PER_UNIT.items() if v == factor)
