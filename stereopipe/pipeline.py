"""`Pipeline`: an ordered list of stages over a `StereoFrame`, built in code or from a configuration.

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

Each entry names a stage type and its options, the fields of that stage's config dataclass in
:mod:`stereopipe.config` (``rectify``: :class:`~stereopipe.config.RectifyConfig`, ``disparity``:
:class:`~stereopipe.config.DisparityConfig`, ...). The ``disparity`` entry takes ``method``
(sgm | cfpnet | auto | compare), ``max_disparity``, ``depth_range``, ``weights``, ``fusion``, ... and
the matchers' options under ``sgm:`` / ``cfpnet:`` (or flat, for the matcher ``method`` names).
An unknown stage or option is named on load, together with the known ones.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from stereopipe.config import (
    DepthConfig,
    DisparityConfig,
    MeshConfig,
    PipelineConfig,
    PointCloudConfig,
    ProcessConfig,
    RectifyConfig,
    StageConfig,
    load_config,
)
from stereopipe.frame import StereoFrame
from stereopipe.stage import Stage


def _rectify(config: RectifyConfig) -> Stage:
    from stereopipe.rectify.stage import RectifyStage

    return RectifyStage(**dataclasses.asdict(config))


def _disparity(config: DisparityConfig) -> Stage:
    from stereopipe.matchers.stage import DisparityStage

    return DisparityStage.from_config(config)


def _depth(config: DepthConfig) -> Stage:
    from stereopipe.depth import DepthStage

    return DepthStage(**dataclasses.asdict(config))


def _pointcloud(config: PointCloudConfig) -> Stage:
    from stereopipe.pointcloud import PointCloudStage

    return PointCloudStage(**dataclasses.asdict(config))


def _mesh(config: MeshConfig) -> Stage:
    from stereopipe.mesh import MeshStage

    return MeshStage(**dataclasses.asdict(config))


#: stage config type -> builder of the stage (stage modules are imported when first built: they load
#: torch or Open3D, which a configuration alone does not need)
STAGE_BUILDERS: dict[type, Callable[[Any], Stage]] = {
    RectifyConfig: _rectify,
    DisparityConfig: _disparity,
    DepthConfig: _depth,
    PointCloudConfig: _pointcloud,
    MeshConfig: _mesh,
}


def build_stage(config: StageConfig) -> Stage:
    """The stage a stage config describes."""
    return STAGE_BUILDERS[type(config)](config)


class Pipeline:
    """An ordered list of stages; calling it runs them in order on a frame."""

    def __init__(self, stages: Iterable[Stage]) -> None:
        self.stages: list[Stage] = list(stages)

    def __call__(self, frame: StereoFrame) -> StereoFrame:
        for stage in self.stages:
            frame = stage(frame)
        return frame

    def __iter__(self) -> Iterator[Stage]:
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
    def from_config(
        cls, config: PipelineConfig | ProcessConfig | Mapping[str, Any] | str | Path
    ) -> Pipeline:
        """Build from a :class:`~stereopipe.config.PipelineConfig`, a mapping with a ``stages`` list or
        a YAML file (see the module docstring)."""
        if isinstance(config, (str, Path)):
            config = load_config(config)
        elif isinstance(config, Mapping):
            config = ProcessConfig.from_dict(config)
        if isinstance(config, ProcessConfig):
            config = config.pipeline
        return cls(build_stage(s) for s in config.stages)

    @classmethod
    def default(cls, method: str = "auto", mesh: bool = False) -> Pipeline:
        """The standard flow: rectify, disparity (``method``), depth, point cloud [, mesh]; for other
        options build a :class:`~stereopipe.config.PipelineConfig` and use :meth:`from_config`."""
        return cls.from_config(PipelineConfig.default(method=method, mesh=mesh))
