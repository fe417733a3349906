"""Coloured Open3D point clouds from the project's own per-pixel 3-D points.

The cloud is built from ``frame.points`` (``DepthStage``), not from Open3D's RGBD path, which
truncates depth at 3 m by default. Colours are the rectified left image's RGB, so a red pixel stays
red. Points stay in the rectified left camera frame (metres, x right, y down, z forward); normals
are oriented toward the camera centre (the origin).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from stereopipe.errors import ConfigError, EmptyResultError, InputError
from stereopipe.frame import StereoFrame
from stereopipe.stage import Stage


def points_to_cloud(
    points: np.ndarray,
    colors: np.ndarray | None = None,
    mask: np.ndarray | None = None,
) -> o3d.geometry.PointCloud:
    """An Open3D cloud of the finite points of an H x W x 3 array (or N x 3), optionally masked.

    Args:
        points: H x W x 3 (or N x 3) float points, NaN invalid.
        colors: same leading shape x 3 uint8 RGB (or float in [0, 1]).
        mask: same leading shape bool; False drops the point.
    """
    pts = np.asarray(points)
    if pts.shape[-1] != 3:
        raise InputError(f"points must have 3 coordinates in the last axis, got shape {pts.shape}")
    keep = np.isfinite(pts).all(axis=-1)
    if mask is not None:
        if mask.shape != keep.shape:
            raise InputError(f"mask shape {mask.shape} does not match points {pts.shape[:-1]}")
        keep &= mask.astype(bool)
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(pts[keep].astype(np.float64))
    if colors is not None:
        col = np.asarray(colors)
        if col.shape[:-1] != keep.shape or col.shape[-1] != 3:
            raise InputError(f"colour image shape {col.shape} does not match points {pts.shape}")
        col = col[keep].astype(np.float64)
        if np.asarray(colors).dtype == np.uint8:
            col /= 255.0
        cloud.colors = o3d.utility.Vector3dVector(col)
    return cloud


def orient_normals_to_camera(cloud: o3d.geometry.PointCloud, camera: np.ndarray | None = None) -> None:
    """Flip each normal so that it points toward ``camera`` (default the origin), in place."""
    c = np.zeros(3) if camera is None else np.asarray(camera, dtype=np.float64)
    cloud.orient_normals_towards_camera_location(c)


class PointCloudStage(Stage):
    """Builds ``frame.cloud`` from ``frame.points`` and the rectified left colours.

    Args:
        z_range: optional ``(z_min, z_max)`` in metres; points outside are dropped.
        min_confidence: drop points whose ``frame.confidence`` is below this (None: keep all).
        voxel_size: voxel down-sampling size in metres (None or 0: none).
        outlier_neighbors, outlier_std: statistical outlier removal (a point is dropped when its mean
            distance to its ``outlier_neighbors`` nearest neighbours exceeds the global mean by more
            than ``outlier_std`` standard deviations); ``outlier_neighbors=0`` disables it.
        normals: estimate normals (``normal_neighbors`` nearest neighbours, oriented to the camera).
    """

    name = "pointcloud"

    def __init__(
        self,
        z_range: tuple[float | None, float | None] | None = None,
        min_confidence: float | None = None,
        voxel_size: float | None = None,
        outlier_neighbors: int = 20,
        outlier_std: float = 2.0,
        normals: bool = True,
        normal_neighbors: int = 30,
    ) -> None:
        if min_confidence is not None and not 0.0 <= min_confidence <= 1.0:
            raise ConfigError(f"min_confidence must be in [0, 1], got {min_confidence}")
        if voxel_size is not None and voxel_size < 0:
            raise ConfigError(f"voxel_size must be >= 0, got {voxel_size}")
        self.z_range = z_range
        self.min_confidence = min_confidence
        self.voxel_size = voxel_size
        self.outlier_neighbors = outlier_neighbors
        self.outlier_std = outlier_std
        self.normals = normals
        self.normal_neighbors = normal_neighbors

    def __repr__(self) -> str:
        return (
            f"PointCloudStage(z_range={self.z_range}, min_confidence={self.min_confidence}, "
            f"voxel_size={self.voxel_size})"
        )

    def run(self, frame: StereoFrame) -> StereoFrame:
        if frame.points is None:
            raise ConfigError("the point-cloud stage needs 3-D points: run the depth stage first")
        pts = frame.points
        image = frame.rectified_left if frame.rectified_left is not None else frame.left
        if image is not None and image.shape[:2] != pts.shape[:2]:
            raise InputError(f"colour image {image.shape[:2]} and points {pts.shape[:2]} differ in size")
        if image is not None and image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=2)
        mask = np.isfinite(pts).all(axis=-1)
        n_valid = int(mask.sum())
        if self.z_range is not None:
            lo, hi = self.z_range
            with np.errstate(invalid="ignore"):
                if lo is not None:
                    mask &= pts[..., 2] >= lo
                if hi is not None:
                    mask &= pts[..., 2] <= hi
        if self.min_confidence is not None and frame.confidence is not None:
            mask &= np.nan_to_num(frame.confidence, nan=0.0) >= self.min_confidence
        cloud = points_to_cloud(pts, image, mask)
        n_kept = len(cloud.points)
        if self.voxel_size:
            cloud = cloud.voxel_down_sample(self.voxel_size)
        n_voxel = len(cloud.points)
        if self.outlier_neighbors and len(cloud.points) > self.outlier_neighbors:
            cloud, _ = cloud.remove_statistical_outlier(self.outlier_neighbors, self.outlier_std)
        if len(cloud.points) == 0:
            raise EmptyResultError(
                f"the point cloud is empty ({n_valid} valid points, {n_kept} after the depth range / "
                "confidence filters): check the disparity, the depth range and min_confidence"
            )
        if self.normals and len(cloud.points) >= 3:
            cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(self.normal_neighbors))
            orient_normals_to_camera(cloud)
        frame.cloud = cloud
        frame.info["pointcloud"] = {
            "points_valid": n_valid,
            "points_after_filters": n_kept,
            "points_after_voxel": n_voxel,
            "points": len(cloud.points),
            "voxel_size": self.voxel_size,
            "min_confidence": self.min_confidence,
            "outlier_removal": [self.outlier_neighbors, self.outlier_std] if self.outlier_neighbors else None,
        }
        return frame
