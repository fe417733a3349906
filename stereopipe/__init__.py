"""stereopipe: calibration + stereo pair -> rectified images, disparity, metric depth, point cloud, mesh.

The flow is a :class:`Pipeline` of stages over a :class:`StereoFrame`::

    from calib.io import load_calibration
    from stereopipe import Pipeline, StereoFrame, read_image

    calib = load_calibration("calib.txt")
    frame = StereoFrame(read_image("im0.png"), read_image("im1.png"), calib)
    frame = Pipeline.default(method="sgm")(frame)
    frame.depth, frame.cloud   # H x W metres (NaN invalid), a stereopipe.cloud.PointCloud (numpy)

Each stage (``stereopipe.rectify.RectifyStage``, ``stereopipe.matchers.DisparityStage``,
``stereopipe.depth.DepthStage``, ``stereopipe.pointcloud.PointCloudStage``, ``stereopipe.mesh.MeshStage``)
can also be used alone.
"""

from __future__ import annotations

import importlib
from typing import Any

#: public name -> the submodule defining it, loaded on first use: ``stereopipe --help`` and the CLI's
#: start-up import none of numpy, calib's readers or the stages.
_EXPORTS = {"Pipeline": "pipeline", "Stage": "stage", "StereoFrame": "frame", "read_image": "images"}


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'stereopipe' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"stereopipe.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})


__all__ = ["Pipeline", "Stage", "StereoFrame", "read_image"]
