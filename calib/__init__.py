"""Camera and stereo-rig models, calibration file readers/writers and chessboard calibration.

- :class:`StereoCalibration` (``calib.model``): the rig, in OpenCV's conventions, metres.
- :func:`load_calibration` / :func:`save_calibration` (``calib.io``): every supported file format,
  chosen by content; stereopipe's own YAML schema is documented in ``calib.formats.stereopipe_yaml``.
- :func:`stereo_rectify` (``calib.rectification``): Bouguet's rectification, ``cv2.stereoRectify`` in numpy.
- :func:`rig_summary` (``calib.summary``): plain numbers for sanity checks.
- ``calib.chessboard``: calibration from chessboard pairs (OpenCV; import it explicitly).

``import calib`` loads numpy and PyYAML, not OpenCV.
"""

from calib.errors import CalibrationError
from calib.io import detect_format, load_calibration, save_calibration
from calib.model import StereoCalibration, q_from_projections
from calib.rectification import StereoRectification, stereo_rectify
from calib.summary import rig_summary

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
