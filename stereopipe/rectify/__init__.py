"""Stereo rectification: Bouguet's method in torch, undistort-rectify maps, and the rectify stage.

- :func:`stereo_rectify`: ``cv2.stereoRectify`` in torch (batched, any device).
- :func:`undistort_rectify_map`: ``cv2.initUndistortRectifyMap`` in torch, from Kornia's ``distort_points``.
- :class:`Rectifier` / :class:`RectifyStage`: maps computed once per calibration and image size, applied
  with ``cv2.remap`` on CPU numpy images and ``kornia.geometry.transform.remap`` on tensors / GPUs.
"""

from stereopipe.rectify.bouguet import StereoRectification, stereo_rectify
from stereopipe.rectify.geometry import RectifiedGeometry
from stereopipe.rectify.maps import map_valid_mask, remap_cv2, remap_torch, to_cv2_maps, undistort_rectify_map
from stereopipe.rectify.undistort import undistort_rectify_points


def __getattr__(name: str):
    # The stage imports stereopipe.frame, which imports this package's geometry: load it lazily.
    if name in ("Rectifier", "RectifyStage"):
        from stereopipe.rectify import stage

        return getattr(stage, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
    "undistort_rectify_map",
    "undistort_rectify_points",
]
