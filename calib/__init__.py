"""Camera and stereo-rig models, calibration file readers/writers and chessboard calibration.

- :class:`StereoCalibration` (``calib.model``): the rig, in OpenCV's conventions, metres.
- :func:`load_calibration` / :func:`save_calibration` (``calib.io``): every supported file format,
  chosen by content; stereopipe's own YAML schema is documented in ``calib.formats.stereopipe_yaml``.
- :func:`calibrate_stereo_chessboard` (``calib.chessboard``): calibration from chessboard pairs.
- :func:`rig_summary` (``calib.summary``): plain numbers for sanity checks.
"""

from calib.chessboard import ChessboardCalibrationResult, calibrate_stereo_chessboard
from calib.errors import CalibrationError
from calib.io import detect_format, load_calibration, save_calibration
from calib.model import StereoCalibration, q_from_projections
from calib.summary import rig_summary

__all__ = [
    "CalibrationError",
    "ChessboardCalibrationResult",
    "StereoCalibration",
    "calibrate_stereo_chessboard",
    "detect_format",
    "load_calibration",
    "q_from_projections",
    "rig_summary",
    "save_calibration",
]
