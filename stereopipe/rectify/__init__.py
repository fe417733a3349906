"""Stereo rectification: undistort-rectify maps, their on-disk cache, and the rectify stage.

- :func:`calib.rectification.stereo_rectify` (re-exported here): ``cv2.stereoRectify`` in numpy, the one
  implementation of the rectified geometry (``stereopipe info`` reports the same numbers).
- :func:`undistort_rectify_map_cv2` (OpenCV, the CPU path) and :func:`undistort_rectify_map` (torch,
  Kornia's ``distort_points``, any device): ``cv2.initUndistortRectifyMap``'s maps.
- :class:`~stereopipe.geometry.RectifiedGeometry` (re-exported here) lives beside ``StereoFrame``.
- :class:`Rectifier` / :class:`RectifyStage`: maps computed once per calibration and image size (and
  cached on disk, :mod:`stereopipe.rectify.cache`), applied with ``cv2.remap`` on CPU numpy images and
  ``kornia.geometry.transform.remap`` on tensors / GPUs. Importing this package loads no torch.
"""

from calib.rectification import StereoRectification, stereo_rectify, undistort_points
from stereopipe.geometry import RectifiedGeometry
from stereopipe.rectify.maps import (
    map_valid_mask,
    remap_cv2,
    remap_torch,
    to_cv2_maps,
    undistort_rectify_map,
    undistort_rectify_map_cv2,
)
from stereopipe.rectify.stage import Rectifier, RectifyStage

__all__ = [
    "RectifiedGeometry",
    "Rectifier",
    "RectifyStage",
    "StereoRectification",
    "map_valid_mask",
    "remap_cv2",
    "remap_torch",
    "stereo_rectify",
    "to_cv2_maps",
    "undistort_points",
    "undistort_rectify_map",
    "undistort_rectify_map_cv2",
]
