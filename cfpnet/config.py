"""Configuration of the CFP-Net network (a plain, serialisable dataclass).

The default configuration is the network of the paper as its authors' code builds it
(4,532,738 parameters without the two unused ``deconv6_*`` modules).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields
from numbers import Integral, Real
from typing import Any

from cfpnet.errors import CFPNetError

PYRAMIDS = ("cfsp", "spp", "aspp")
UPSAMPLINGS = ("deconv", "trilinear")

#: Ranges every field is checked against (a configuration read from a file is untrusted): wide enough for
#: any network worth training, narrow enough that no field alone asks for an absurd network.
LIMITS: dict[str, tuple[float, float]] = {
    "max_disparity": (4, 4096),
    "width": (0.0, 8.0),          # exclusive lower bound
    "blocks": (1, 128),           # per stage
    "levels": (1, 16),            # pyramid levels (entries of dilations / pool_sizes)
    "dilations": (1, 1024),
    "pool_sizes": (1, 4096),
}


def _default_dilations() -> tuple[tuple[int, int], ...]:
    return ((32, 1), (16, 1), (8, 4), (6, 1))


def _fail(name: str, expected: str, value: Any) -> CFPNetError:
    shown = repr(value)
    if len(shown) > 80:
        shown = shown[:77] + "..."
    return CFPNetError(f"CFPNetConfig.{name}: expected {expected}, got {shown}")


def _int_in(name: str, value: Any, key: str) -> int:
    lo, hi = LIMITS[key]
    if isinstance(value, bool) or not isinstance(value, Integral) or not lo <= int(value) <= hi:
        raise _fail(name, f"an integer in [{lo}, {hi}]", value)
    return int(value)


def _sequence(name: str, value: Any, expected: str) -> Sequence[Any]:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise _fail(name, expected, value)
    return value


@dataclass(frozen=True)
class CFPNetConfig:
    """Hyper-parameters of CFP-Net.

    Attributes:
        max_disparity: number of disparity hypotheses D (pixels, full resolution); a multiple of 4.
            The 3D encoder needs D/4 to be a multiple of 8 (D a multiple of 32); other multiples of 4
            are served by building the cost volume up to the next multiple of 32 and restricting the
            soft-argmin to 0..D-1.
        pyramid: "cfsp" (dilated + pooling branch per level, shared level fusion: the paper's network),
            "spp" (pooling branches only) or "aspp" (dilated branches only). Single-branch variants have
            no level fusion module (nothing to fuse), as the authors' code does when a branch is removed.
        width: channel multiplier applied to every layer (1.0 = paper). Channels are
            ``max(1, round(c * width))``.
        blocks: BasicBlocks per LFE stage (paper code: 3/8/3).
        dilations: per pyramid level, (first, second) dilation of the dilated branch.
        pool_sizes: per pyramid level, kernel = stride of the average pool at 1/4 resolution. When the
            1/4 map is smaller than a kernel, the kernel is clamped to the map size (see
            ``cfpnet.model.pyramid.ClampedAvgPool2d``).
        upsampling: "deconv" (the paper: two transposed 3D convolutions 32->32->1) or "trilinear"
            (a 1x1x1 conv 32->1 at 1/4 and trilinear upsampling of the cost; cheaper to train).
        keep_unused: also build the two modules the authors' code builds but never uses
            (``deconv6_1``, ``deconv6_2``, here ``aggregation.path_{a,b}.unused``; 155,776 parameters)
            so that their state dict loads strictly.

    Every field is type- and range-checked on construction (:data:`LIMITS`; integers must be integers,
    not floats, strings or bools), so a configuration read from an untrusted file fails here with a
    :class:`CFPNetError` naming the field. The size of the network a configuration describes is
    :func:`cfpnet.model.size.parameter_count` (checkpoints refuse more than
    ``cfpnet.checkpoint.MAX_PARAMETERS``).
    """

    max_disparity: int = 192
    pyramid: str = "cfsp"
    width: float = 1.0
    blocks: tuple[int, int, int] = (3, 8, 3)
    dilations: tuple[tuple[int, int], ...] = field(default_factory=_default_dilations)
    pool_sizes: tuple[int, ...] = (64, 32, 16, 8)
    upsampling: str = "deconv"
    keep_unused: bool = False

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check every field's type and range (:data:`LIMITS`) and normalise sequences to tuples of
        ints; raise :class:`CFPNetError` naming the field and what was expected."""
        lo_d, hi_d = LIMITS["max_disparity"]
        d = self.max_disparity
        if isinstance(d, bool) or not isinstance(d, Integral) or not lo_d <= int(d) <= hi_d or int(d) % 4:
            raise _fail("max_disparity", f"a multiple of 4 in [{lo_d}, {hi_d}]", d)
        if not isinstance(self.pyramid, str) or self.pyramid not in PYRAMIDS:
            raise _fail("pyramid", f"one of {PYRAMIDS}", self.pyramid)
        w = self.width
        _, hi_w = LIMITS["width"]
        if isinstance(w, bool) or not isinstance(w, Real) or not math.isfinite(float(w)) \
                or not 0.0 < float(w) <= hi_w:
            raise _fail("width", f"a channel multiplier in (0, {hi_w:g}]", w)
        blocks = _sequence("blocks", self.blocks, "three block counts")
        if len(blocks) != 3:
            raise _fail("blocks", "three block counts", blocks)
        blocks = tuple(_int_in("blocks", b, "blocks") for b in blocks)
        lo_l, hi_l = LIMITS["levels"]
        dilations = _sequence("dilations", self.dilations, "a list of (d1, d2) pairs, one per pyramid level")
        pools = _sequence("pool_sizes", self.pool_sizes, "a list of pool sizes, one per pyramid level")
        if not lo_l <= len(pools) <= hi_l:
            raise _fail("pool_sizes", f"{lo_l} to {hi_l} pyramid levels", pools)
        if len(dilations) != len(pools):
            raise CFPNetError("CFPNetConfig.dilations/pool_sizes: expected one entry per pyramid level each, "
                              f"got {len(dilations)} and {len(pools)}")
        pairs = []
        for pair in dilations:
            pair = _sequence("dilations", pair, "(d1, d2) pairs of integers")
            if len(pair) != 2:
                raise _fail("dilations", "(d1, d2) pairs of integers", pair)
            pairs.append((_int_in("dilations", pair[0], "dilations"), _int_in("dilations", pair[1], "dilations")))
        pools = tuple(_int_in("pool_sizes", k, "pool_sizes") for k in pools)
        if not isinstance(self.upsampling, str) or self.upsampling not in UPSAMPLINGS:
            raise _fail("upsampling", f"one of {UPSAMPLINGS}", self.upsampling)
        if not isinstance(self.keep_unused, bool):
            raise _fail("keep_unused", "true or false", self.keep_unused)
        object.__setattr__(self, "max_disparity", int(d))
        object.__setattr__(self, "width", float(w))
        object.__setattr__(self, "blocks", blocks)
        object.__setattr__(self, "dilations", tuple(pairs))
        object.__setattr__(self, "pool_sizes", pools)

    def channels(self, c: int) -> int:
        """Channel count of a layer that has ``c`` channels in the paper's network."""
        return max(1, int(round(c * float(self.width))))

    @property
    def volume_disparities(self) -> int:
        """Disparities the network computes internally (``max_disparity`` rounded up to 32)."""
        return -(-self.max_disparity // 32) * 32

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict (tuples become lists)."""
        d = asdict(self)
        d["blocks"] = list(self.blocks)
        d["dilations"] = [list(x) for x in self.dilations]
        d["pool_sizes"] = list(self.pool_sizes)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CFPNetConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`CFPNetError`."""
        if isinstance(d, CFPNetConfig):
            return d
        if not isinstance(d, dict):
            raise CFPNetError(f"CFPNetConfig.from_dict: expected a dict, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(str(k) for k in d if k not in known)
        if unknown:
            raise CFPNetError(f"CFPNetConfig: unknown field(s) {unknown}; known fields are {sorted(known)}")
        return cls(**d)
