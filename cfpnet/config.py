"""Configuration of the CFP-Net network (a plain, serialisable dataclass).

The default configuration is the network of the paper as its authors' code builds it
(4,532,738 parameters without the two unused ``deconv6_*`` modules).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

from cfpnet.errors import CFPNetError

PYRAMIDS = ("cfsp", "spp", "aspp")
UPSAMPLINGS = ("deconv", "trilinear")


def _default_dilations() -> tuple[tuple[int, int], ...]:
    return ((32, 1), (16, 1), (8, 4), (6, 1))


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
            (``deconv6_1``, ``deconv6_2``; 155,776 parameters) so that their state dict loads strictly.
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
        object.__setattr__(self, "blocks", tuple(int(b) for b in self.blocks))
        object.__setattr__(self, "dilations", tuple((int(a), int(b)) for a, b in self.dilations))
        object.__setattr__(self, "pool_sizes", tuple(int(p) for p in self.pool_sizes))
        self.validate()

    def validate(self) -> None:
        """Raise :class:`CFPNetError` naming the field when a value is out of range."""
        if not isinstance(self.max_disparity, int) or self.max_disparity < 4 or self.max_disparity % 4:
            raise CFPNetError(
                f"CFPNetConfig.max_disparity: expected a positive multiple of 4, got {self.max_disparity!r}"
            )
        if self.pyramid not in PYRAMIDS:
            raise CFPNetError(f"CFPNetConfig.pyramid: expected one of {PYRAMIDS}, got {self.pyramid!r}")
        if not (0.0 < float(self.width) <= 8.0):
            raise CFPNetError(f"CFPNetConfig.width: expected a multiplier in (0, 8], got {self.width!r}")
        if len(self.blocks) != 3 or min(self.blocks) < 1:
            raise CFPNetError(f"CFPNetConfig.blocks: expected three counts >= 1, got {self.blocks!r}")
        if len(self.dilations) != len(self.pool_sizes) or not self.pool_sizes:
            raise CFPNetError(
                "CFPNetConfig.dilations/pool_sizes: expected one entry per pyramid level each, got "
                f"{len(self.dilations)} and {len(self.pool_sizes)}"
            )
        if min(min(d) for d in self.dilations) < 1 or min(self.pool_sizes) < 1:
            raise CFPNetError("CFPNetConfig.dilations/pool_sizes: expected positive integers")
        if self.upsampling not in UPSAMPLINGS:
            raise CFPNetError(
                f"CFPNetConfig.upsampling: expected one of {UPSAMPLINGS}, got {self.upsampling!r}"
            )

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
        unknown = sorted(set(d) - known)
        if unknown:
            raise CFPNetError(f"CFPNetConfig: unknown field(s) {unknown}; known fields are {sorted(known)}")
        kw = dict(d)
        for key in ("blocks", "pool_sizes"):
            if key in kw:
                kw[key] = tuple(kw[key])
        if "dilations" in kw:
            kw["dilations"] = tuple(tuple(x) for x in kw["dilations"])
        try:
            return cls(**kw)
        except TypeError as exc:  # wrong value types
            raise CFPNetError(f"CFPNetConfig: {exc}") from exc
