"""Deriving the disparity search range of a matcher from the rig and an optional depth range.

For a rectified pair, a point at depth ``Z`` has disparity ``d = f·B/Z − doffs`` (``f`` the rectified
focal length in pixels, ``B`` the baseline, ``doffs`` the principal-point offset of the right camera).
A nearest depth ``z_min`` bounds the largest disparity, a farthest depth ``z_max`` the smallest one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from calib.summary import plausible_ndisp
from stereopipe.errors import ConfigError
from stereopipe.geometry import RectifiedGeometry

#: SGBM's ``numDisparities`` must be a multiple of this.
DISPARITY_STEP = 16


def round_up(n: float, step: int = DISPARITY_STEP) -> int:
    """Smallest multiple of ``step`` that is >= ``n`` (and >= ``step``)."""
    return max(step, int(math.ceil(n / step)) * step)


@dataclass
class DisparityRange:
    """A disparity search window ``[min_disparity, min_disparity + num_disparities)`` in pixels.

    Attributes:
        min_disparity: smallest disparity searched (may be negative for rigs with ``doffs > 0``).
        num_disparities: number of disparities searched, a multiple of 16.
        source: how the range was chosen ("max_disparity", "depth_range", "ndisp", "default", or the
            label of the caller's ``fallback``).
        warnings: why a requested value was clamped or ignored (shown in the report).
    """

    min_disparity: int
    num_disparities: int
    source: str
    warnings: list[str] = field(default_factory=list)

    @property
    def max_disparity(self) -> int:
        """Largest disparity searched (inclusive)."""
        return self.min_disparity + self.num_disparities - 1


def _max_reasonable(width: int) -> int:
    """Largest num_disparities accepted for an image ``width`` pixels wide: half the width, in steps of 16.

    A disparity of half the image width already means the object is closer than twice the baseline
    times the focal-length-to-half-width ratio; bigger search ranges only waste time and memory.
    """
    return max(DISPARITY_STEP, (width // 2) // DISPARITY_STEP * DISPARITY_STEP)


def _default(width: int) -> int:
    """Search range used when nothing else is known: a quarter of the width, at most 256."""
    return min(256, round_up(width / 4))


def disparity_range(
    width: int,
    geometry: RectifiedGeometry | None = None,
    max_disparity: int | None = None,
    depth_range: tuple[float, float | None] | None = None,
    ndisp: int | None = None,
    fallback: tuple[float, str] | None = None,
) -> DisparityRange:
    """The disparity search window for an image ``width`` pixels wide (along the baseline).

    ``max_disparity`` and ``ndisp`` count disparities (0 .. N-1 are searched), as Middlebury's ndisp does.
    Priority: an explicit ``max_disparity``; else ``depth_range = (z_min, z_max)`` (in the units of
    the geometry's baseline, z_max may be None or inf) through ``d = f·B/z − doffs``; else the
    calibration's ``ndisp`` (e.g. Middlebury's calib.txt); else ``fallback = (disparities, source)``
    if the caller knows a bound (the evaluation: a dataset convention or the ground-truth range); else
    a quarter of the width (at most 256). ``num_disparities``
    is rounded up to a multiple of 16. Values that cannot be right (``ndisp`` >= the image width, as
    ETH3D's calib.txt gives, or a range wider than half the image) are clamped to half the width
    and a warning says so; they never raise.

    Raises:
        ConfigError: a depth range without geometry, or with z_min <= 0 or z_max <= z_min.
    """
    warnings: list[str] = []
    cap = _max_reasonable(width)
    min_d = 0
    if max_disparity is not None:
        if max_disparity <= 0:
            raise ConfigError(f"max_disparity must be a positive number of pixels, got {max_disparity}")
        num, source = round_up(max_disparity), "max_disparity"
    elif depth_range is not None:
        if geometry is None:
            raise ConfigError("a depth range needs a calibration (focal length and baseline)")
        z_min, z_max = depth_range
        if not (z_min > 0) or (z_max is not None and not z_max > z_min):
            raise ConfigError(f"depth range must satisfy 0 < z_min < z_max, got {depth_range}")
        fb, doffs = geometry.focal * geometry.baseline, geometry.doffs
        d_hi = fb / z_min - doffs
        if z_max is not None and math.isfinite(z_max):
            min_d = int(math.floor(fb / z_max - doffs))
        if d_hi <= min_d:
            raise ConfigError(
                f"depth range {depth_range} maps to no positive disparity "
                f"(f·B = {fb:.4g}, doffs = {doffs:.4g})"
            )
        num, source = round_up(d_hi - min_d + 1), "depth_range"
    elif plausible_ndisp(ndisp, width) is not None:
        num, source = round_up(ndisp), "ndisp"
    else:
        num, source = (round_up(fallback[0]), fallback[1]) if fallback is not None else (_default(width), "default")
        if ndisp is not None and ndisp > 0:
            warnings.append(
                f"calibration ndisp = {ndisp} is not smaller than the image width {width}: ignored, "
                f"searching {num} disparities instead (pass a max disparity or depth range to choose)"
            )
    if num > cap:
        warnings.append(
            f"disparity range of {num} px ({source}) is more than half the image width {width}: "
            f"clamped to {cap}"
        )
        num = cap
    return DisparityRange(min_disparity=min_d, num_disparities=num, source=source, warnings=warnings)
