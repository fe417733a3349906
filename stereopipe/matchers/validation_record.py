"""The validation record of a set of CFP-Net weights against SGM: ``metadata["validation"]``.

``scripts/ship_weights.py`` writes it from ``stereopipe eval`` results; ``--method auto`` and the
fusion default (:mod:`stereopipe.matchers.select`) read it. One schema, :class:`ValidationRecord`::

    {"scenes": ["family/scene", ...], "metric": "bad-2_all", "lower_is_better": true,
     "cfpnet": {scene: value}, "sgm": {scene: value}, "cfpnet_mean": m, "sgm_mean": m,
     "fusion_mean": m or absent, "command": "stereopipe eval ...", "tables": {...}}
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

from stereopipe.errors import StereopipeError


class ValidationRecordError(StereopipeError, ValueError):
    """A validation record that is missing a field or holds an unusable value."""


def _finite(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValidationRecordError(f"validation record: {name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValidationRecordError(f"validation record: {name} must be finite, got {v}")
    return v


def _mean(values: Sequence[float]) -> float:
    return math.fsum(values) / len(values) if values else float("nan")


@dataclass(frozen=True)
class ValidationRecord:
    """Per-scene values of one metric for the weights and for SGM on the same held-out scenes.

    Attributes:
        scenes: the held-out scene names (``family/scene``).
        metric: the deciding metric, e.g. ``"bad-2_all"`` (bad-2, a missing prediction counted as bad).
        cfpnet_mean, sgm_mean: the metric's mean over ``scenes`` for the weights and for SGM.
        cfpnet, sgm: the per-scene values (may be empty in a record that keeps only the means).
        lower_is_better: direction of the metric.
        fusion_mean: the mean with per-pixel fusion with SGM (``eval --fusion``), if measured.
        command: the ``stereopipe eval`` commands that produced the numbers.
        tables: other metrics per method and scene, kept for the model card.
    """

    scenes: tuple[str, ...]
    metric: str
    cfpnet_mean: float
    sgm_mean: float
    cfpnet: Mapping[str, float] = field(default_factory=dict)
    sgm: Mapping[str, float] = field(default_factory=dict)
    lower_is_better: bool = True
    fusion_mean: float | None = None
    command: str = ""
    tables: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "scenes", tuple(str(s) for s in self.scenes))
        if not isinstance(self.metric, str) or not self.metric:
            raise ValidationRecordError(f"validation record: metric must be a name, got {self.metric!r}")
        object.__setattr__(self, "cfpnet_mean", _finite("cfpnet_mean", self.cfpnet_mean))
        object.__setattr__(self, "sgm_mean", _finite("sgm_mean", self.sgm_mean))
        if self.fusion_mean is not None:
            object.__setattr__(self, "fusion_mean", _finite("fusion_mean", self.fusion_mean))
        for name in ("cfpnet", "sgm"):
            values = getattr(self, name)
            if not isinstance(values, Mapping):
                raise ValidationRecordError(f"validation record: {name} must map scenes to values")
            missing = [s for s in self.scenes if values and s not in values]
            if missing:
                raise ValidationRecordError(f"validation record: no {name} value for scenes {missing}")
            object.__setattr__(self, name, {str(s): float(v) for s, v in values.items()})
        if not isinstance(self.lower_is_better, bool):
            raise ValidationRecordError(
                f"validation record: lower_is_better must be true or false, got {self.lower_is_better!r}")

    @classmethod
    def from_scores(
        cls,
        metric: str,
        cfpnet: Mapping[str, float],
        sgm: Mapping[str, float],
        *,
        fusion: Mapping[str, float] | None = None,
        lower_is_better: bool = True,
        command: str = "",
        tables: Mapping[str, Any] | None = None,
    ) -> ValidationRecord:
        """A record from per-scene values (same scenes for every method); the means are computed."""
        scenes = sorted(cfpnet)
        for name, values in (("sgm", sgm), ("fusion", fusion)):
            if values is not None and set(values) != set(scenes):
                raise ValidationRecordError(
                    f"validation record: cfpnet and {name} cover different scenes: "
                    f"{sorted(set(values) ^ set(scenes))}")
        return cls(
            scenes=tuple(scenes),
            metric=metric,
            cfpnet_mean=_mean([cfpnet[s] for s in scenes]),
            sgm_mean=_mean([sgm[s] for s in scenes]),
            cfpnet=dict(cfpnet),
            sgm=dict(sgm),
            lower_is_better=lower_is_better,
            fusion_mean=None if fusion is None else _mean([fusion[s] for s in scenes]),
            command=command,
            tables=dict(tables or {}),
        )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ValidationRecord:
        """Read the stored mapping. Raises ValidationRecordError naming what is missing or wrong."""
        if not isinstance(data, Mapping):
            raise ValidationRecordError(f"validation record: expected a mapping, got {type(data).__name__}")
        missing = [k for k in ("cfpnet_mean", "sgm_mean") if k not in data]
        if missing:
            raise ValidationRecordError(f"validation record: no {', '.join(missing)}")
        known = {f.name for f in fields(cls)}
        return cls(**{
            "scenes": tuple(data.get("scenes") or ()),
            "metric": data.get("metric", "metric"),
            **{k: v for k, v in data.items() if k in known and k not in ("scenes", "metric")},
        })

    @classmethod
    def from_metadata(cls, metadata: Mapping[str, Any]) -> ValidationRecord | None:
        """The record in a checkpoint's metadata, or None when it has none (malformed: raises)."""
        v = metadata.get("validation") if isinstance(metadata, Mapping) else None
        return None if v is None else cls.from_dict(v)

    def to_dict(self) -> dict[str, Any]:
        """The mapping stored as ``metadata["validation"]`` (``fusion_mean`` only when measured)."""
        out: dict[str, Any] = {
            "scenes": list(self.scenes),
            "metric": self.metric,
            "lower_is_better": self.lower_is_better,
            "cfpnet": dict(self.cfpnet),
            "sgm": dict(self.sgm),
            "cfpnet_mean": self.cfpnet_mean,
            "sgm_mean": self.sgm_mean,
            "command": self.command,
            "tables": dict(self.tables),
        }
        if self.fusion_mean is not None:
            out["fusion_mean"] = self.fusion_mean
        return out

    def _better(self, a: float, b: float) -> bool:
        return a < b if self.lower_is_better else a > b

    @property
    def beats_sgm(self) -> bool:
        """Whether the weights' mean is better than SGM's."""
        return self._better(self.cfpnet_mean, self.sgm_mean)

    @property
    def fusion_beats_sgm(self) -> bool:
        """Whether the fused output's mean is better than SGM's (False when not measured)."""
        return self.fusion_mean is not None and self._better(self.fusion_mean, self.sgm_mean)

    @property
    def fusion_helps(self) -> bool:
        """Whether fusion with SGM is better than the network alone (False when not measured)."""
        return self.fusion_mean is not None and self._better(self.fusion_mean, self.cfpnet_mean)
