"""Camera and stereo-rig models, calibration file readers/writers and chessboard calibration."""

from calib.errors import CalibrationError
from calib.model import StereoCalibration, q_from_projections

__all__ = ["CalibrationError", "StereoCalibration", "q_from_projections"]
