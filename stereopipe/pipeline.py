"""`Pipeline`: an ordered list of stages over a `StereoFrame`, built in code or from YAML.

Example:
    >>> from calib import load_calibration
    >>> from stereopipe import Pipeline, StereoFrame, read_image
    >>> pipe = Pipeline.default(method="sgm")
    >>> frame = StereoFrame(read_image("im0.png"), read_image("im1.png"), load_calibration("calib.txt"))
    >>> frame = pipe(frame)          # frame.disparity, frame.depth, frame.cloud ...

YAML configuration (``stereopipe process --config FILE``)::

    stages:
      - rectify: {alpha: 0}
      - disparity: {method: sgm, mode: sgbm_3way}
      - depth: {}
      - pointcloud: {voxel_size: 0.005}
      - mesh: {method: poisson}

Each entry names a stage type and the keyword arguments of its constructor (see ``STAGE_TYPES``).
The ``disparity`` entry takes ``method`` (sgm | cfpnet | auto | compare), ``max_disparity`` and
``depth_range`` and passes the remaining keys to the matcher.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from stereopipe.errors import ConfigError
from stereopipe.frame import StereoFrame
from stereopipe.stage import Stage

# stage type -> (module, class)
STAGE_TYPES: dict[str, tuple[str, str]] = {
    "rectify": ("stereopipe.rectify", "RectifyStage"),
    "depth": ("stereopipe.depth", "DepthStage"),
    "pointcloud": ("stereopipe.pointcloud", "PointCloudStage"),
    "mesh": ("stereopipe.mesh", "MeshStage"),
}


def _stage_class(kind: str) -> type[Stage]:
    module, cls = STAGE_TYPES[kind]
    return getattr(importlib.import_module(module), cls)


def _construct(factory: Callable[..., Any], kind: str, options: dict[str, Any]) -> Any:
    params = inspect.signature(factory).parameters
    if not any(p.kind == p.VAR_KEYWORD for p in params.values()):
        unknown = sorted(set(options) - set(params))
        if unknown:
            allowed = ", ".join(n for n in params if n != "self") or "none"
            raise ConfigError(f"stage '{kind}': unknown option(s) {', '.join(unknown)} (allowed: {allowed})")
    try:
        return factory(**options)
    except TypeError as exc:
        raise ConfigError(f"stage '{kind}': {exc}") from exc


def build_stage(kind: str, options: dict[str, Any] | None = None) -> Stage:
    """Build one stage from its type name and constructor options."""
    options = dict(options or {})
    if kind == "disparity":
        from stereopipe.matchers.stage import build_disparity_stage

        return build_disparity_stage(**options)
    if kind not in STAGE_TYPES:
        known = ", ".join(sorted([*STAGE_TYPES, "disparity"]))
        raise ConfigError(f"unknown stage type '{kind}' (known: {known})")
    return _construct(_stage_class(kind), kind, options)


class Pipeline:
    """An ordered list of stages; calling it runs them in order on a frame."""

    def __init__(self, stages: Iterable[Stage]) -> None:
        self.stages: list[Stage] = list(stages)

    def __call__(self, frame: StereoFrame) -> StereoFrame:
        for stage in self.stages:
            frame = stage(frame)
        return frame

    def __iter__(self):
        return iter(self.stages)

    def __len__(self) -> int:
        return len(self.stages)

    def __getitem__(self, name_or_index: str | int) -> Stage:
        if isinstance(name_or_index, int):
            return self.stages[name_or_index]
        for stage in self.stages:
            if stage.name == name_or_index:
                return stage
        raise KeyError(name_or_index)

    def __repr__(self) -> str:
        return "Pipeline([" + ", ".join(repr(s) for s in self.stages) + "])"

    @classmethod
    def from_config(cls, config: dict[str, Any] | str | Path) -> Pipeline:
        """Build from a dict or a YAML file with a ``stages`` list (see the module docstring)."""
        if not isinstance(config, dict):
            config = load_config(config)
        stages_cfg = config.get("stages")
        if not isinstance(stages_cfg, list) or not stages_cfg:
            raise ConfigError("config needs a non-empty 'stages' list")
        stages = []
        for i, entry in enumerate(stages_cfg):
            if isinstance(entry, str):
                kind, options = entry, {}
            elif isinstance(entry, dict) and len(entry) == 1:
                kind, options = next(iter(entry.items()))
                options = options or {}
            else:
                raise ConfigError(f"stages[{i}]: expected a stage name or a one-key mapping, got {entry!r}")
            if not isinstance(options, dict):
                raise ConfigError(f"stages[{i}] ({kind}): options must be a mapping, got {options!r}")
            stages.append(build_stage(kind, options))
        return cls(stages)

    @classmethod
    def default(
        cls,
        method: str = "auto",
        mesh: bool = False,
        device: str = "cpu",
        max_disparity: int | None = None,
        depth_range: tuple[float, float] | None = None,
        weights: str | None = None,
        fusion: bool | None = None,
    ) -> Pipeline:
        """The standard flow: rectify, disparity, depth, point cloud [, mesh]."""
        stages: list[Stage] = [
            build_stage("rectify", {"device": device} if device != "cpu" else {}),
            build_stage(
                "disparity",
                {
                    "method": method,
                    "device": device,
                    "max_disparity": max_disparity,
                    "depth_range": depth_range,
                    "weights": weights,
                    "fusion": fusion,
                },
            ),
            build_stage("depth", {"z_range": depth_range} if depth_range else {}),
            # the cloud holds measured pixels only: hole-filled or unmatched ones have confidence 0
            build_stage("pointcloud", {"min_confidence": 0.01}),
        ]
        if mesh:
            stages.append(build_stage("mesh"))
        return cls(stages)


def load_config(path: str | Path) -> dict[str, Any]:
    """Read a YAML pipeline configuration, with errors that name the file."""
    import yaml

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: no such config file")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML ({exc})") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping at the top level")
    return data
