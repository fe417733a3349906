"""Camera and stereo-rig models, calibration file readers/writers and chessboard calibration.

- :class:`StereoCalibration` (``calib.model``): the rig, in OpenCV's conventions, metres.
- :func:`load_calibration` / :func:`save_calibration` (``calib.io``): every supported file format,
  chosen by content; stereopipe's own YAML schema is documented in ``calib.formats.stereopipe_yaml``.
- :func:`stereo_rectify` (``calib.rectification``): Bouguet's rectification, ``cv2.stereoRectify`` in numpy.
- :func:`rig_summary` (``calib.summary``): plain numbers for sanity checks.
- ``calib.chessboard``: calibration from chessboard pairs (OpenCV; import it explicitly).

``import calib`` loads nothing heavy: the public names below load their modules on first use (numpy and
PyYAML for most, never OpenCV), so that a command's ``--help`` starts fast.
"""

from __future__ import annotations

import importlib
from typing import Any

from calib.errors import CalibrationError

#: public name -> the submodule defining it (loaded on first use)
_EXPORTS = {
    "detect_format": "io", "load_calibration": "io", "save_calibration": "io",
    "StereoCalibration": "model", "q_from_projections": "model",
    "StereoRectification": "rectification", "stereo_rectify": "rectification", "rig_summary": "summary",
}


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'calib' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"calib.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})


__all__ = [
    "CalibrationError",
    "StereoCalibration",
    "StereoRectification",
    "detect_format",
    "load_calibration",
    "q_from_projections",
    "rig_summary",
    "save_calibration",
    "stereo_rectify",
]
