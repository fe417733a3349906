"""Coloured point clouds (:class:`stereopipe.cloud.PointCloud`, numpy) from the per-pixel 3-D points.

The cloud is built from ``frame.points`` (``DepthStage``), not from Open3D's RGBD path, which
truncates depth at 3 m by default. Colours are the rectified left image's RGB (uint8), so a red pixel
stays red. Points stay in the rectified left camera frame (float32 metres, x right, y down, z
forward); normals are oriented toward the camera centre (the origin).

A single view's points are an organised ``H x W`` grid, so by default the stage cleans and orients
the cloud on that grid (:mod:`stereopipe.grid`, O(H·W) array operations): flying pixels on depth
discontinuities are dropped and normals come from neighbouring pixels. Open3D's k-NN normals and
statistical outlier removal remain as options (``normals="knn"``, ``outliers="statistical"``), for
clouds where a k-NN search is wanted anyway. Open3D is imported only by those options and by voxel
down-sampling (``voxel_size``); the default stage is numpy alone.
"""

from __future__ import annotations

import numpy as np

from stereopipe.cloud import PointCloud, finite_points, unit_rows
from stereopipe.errors import ConfigError, EmptyResultError, InputError
from stereopipe.frame import StereoFrame
from stereopipe.grid import flying_pixels, grid_normals
from stereopipe.stage import Stage

#: normal estimation: from grid neighbours, Open3D k-NN (+ orientation to the camera), or none
NORMALS = ("grid", "knn", "none")
#: outlier removal: grid flying pixels, Open3D statistical outlier removal, or none
OUTLIERS = ("grid", "statistical", "none")


def normals_method(normals: str | bool) -> str:
    """The normal method a ``normals`` option names (True: the default ``"grid"``, False: ``"none"``)."""
    if normals is True:
        return "grid"
    if normals is False:
        return "none"
    if not isinstance(normals, str) or normals.lower() not in NORMALS:
        raise ConfigError(f"normals must be one of {', '.join(NORMALS)} (or true / false), got {normals!r}")
    return normals.lower()


def points_to_cloud(
    points: np.ndarray,
    colors: np.ndarray | None = None,
    mask: np.ndarray | None = None,
) -> PointCloud:
    """A :class:`~stereopipe.cloud.PointCloud` of the finite points of an H x W x 3 array (or N x 3).

    Args:
        points: H x W x 3 (or N x 3) float points in metres, NaN invalid.
        colors: same leading shape x 3 uint8 RGB (or float in [0, 1]).
        mask: same leading shape bool; False drops the point.
    """
    pts = np.asarray(points)
    if pts.shape[-1] != 3:
        raise InputError(f"points must have 3 coordinates in the last axis, got shape {pts.shape}")
    keep = finite_points(pts)
    if mask is not None:
        if mask.shape != keep.shape:
            raise InputError(f"mask shape {mask.shape} does not match points {pts.shape[:-1]}")
        keep &= mask.astype(bool)
    col = None
    if colors is not None:
        col = np.asarray(colors)
        if col.shape[:-1] != keep.shape or col.shape[-1] != 3:
            raise InputError(f"colour image shape {col.shape} does not match points {pts.shape}")
        col = col[keep]
    return PointCloud(pts[keep], col)


def orient_normals_to_camera(normals: np.ndarray, points: np.ndarray, camera: np.ndarray | None = None) -> np.ndarray:
    """N x 3 ``normals`` with each flipped, where needed, to point toward ``camera`` (default the origin)."""
    c = np.zeros(3, np.float32) if camera is None else np.asarray(camera, dtype=np.float32)
    away = np.einsum("ij,ij->i", normals, c - points) < 0
    return np.where(away[:, None], -normals, normals)


def voxel_down_sample(cloud: PointCloud, voxel_size: float) -> PointCloud:
    """Open3D's voxel down-sampling (colours and normals averaged per voxel, normals renormalised)."""
    o3d_cloud = cloud.to_open3d().voxel_down_sample(voxel_size)
    out = PointCloud.from_open3d(o3d_cloud)
    if out.normals is not None:  # voxel averages of unit normals are shorter than 1
        out.normals = unit_rows(out.normals)
    return out


def statistical_inliers(cloud: PointCloud, neighbors: int, std: float) -> np.ndarray:
    """Indices of the points Open3D's statistical outlier removal keeps (see :class:`PointCloudStage`)."""
    _, index = cloud.to_open3d().remove_statistical_outlier(neighbors, std)
    return np.asarray(index, dtype=np.int64)


def knn_normals(cloud: PointCloud, neighbors: int, camera: np.ndarray | None = None) -> np.ndarray:
    """N x 3 float32 normals from Open3D's k-NN estimate, oriented toward ``camera`` (default origin)."""
    import open3d as o3d

    o3d_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points.astype(np.float64)))
    o3d_cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(neighbors))
    normals = np.asarray(o3d_cloud.normals).astype(np.float32)
    return orient_normals_to_camera(normals, cloud.points, camera)


#: ``min_confidence="auto"`` without a matcher's advice: SGM's filled pixels (confidence 0) are dropped.
DEFAULT_MIN_CONFIDENCE = 0.01


class PointCloudStage(Stage):
    """Builds ``frame.cloud`` (a :class:`~stereopipe.cloud.PointCloud`) from ``frame.points`` (an
    ``H x W x 3`` grid) and the rectified left colours.

    In order: drop invalid and unconfident pixels; drop flying pixels (``outliers="grid"``); keep
    ``z_range``; estimate grid normals (``normals="grid"``); build the cloud; voxel down-sampling;
    statistical outlier removal (``outliers="statistical"``); k-NN normals (``normals="knn"``).

    Args:
        z_range: optional ``(z_min, z_max)`` in metres; points outside are dropped.
        min_confidence: drop points whose ``frame.confidence`` is below this (None: keep all;
            ``"auto"``: the threshold the matcher advises in ``info["cloud_min_confidence"]``, else
            :data:`DEFAULT_MIN_CONFIDENCE`, which keeps SGM's measured pixels and drops its filled ones).
        voxel_size: voxel down-sampling size in metres (None or 0: none); colours and normals are
            averaged per voxel.
        outliers: ``"grid"`` (default): drop pixels whose relative depth jump to an 8-neighbour
            exceeds ``max_depth_jump`` (:func:`stereopipe.grid.flying_pixels`), and with
            ``hole_border`` those next to an invalid or unconfident pixel; ``"statistical"``: Open3D's
            statistical outlier removal (a point is dropped when its mean distance to its
            ``outlier_neighbors`` nearest neighbours exceeds the global mean by more than
            ``outlier_std`` standard deviations; ``outlier_neighbors=0`` disables it); ``"none"``.
        max_depth_jump: relative depth difference ``|z_p - z_q| / min(z_p, z_q)`` above which two
            neighbouring pixels are on different surfaces (grid outliers, grid normals).
        hole_border: with ``outliers="grid"``, also drop pixels bordering a hole (a depth edge that
            the jump test cannot see because the other side has no depth).
        outlier_neighbors, outlier_std: the statistical outlier removal's parameters.
        normals: ``"grid"`` (default; True means the same): cross products of neighbouring pixels'
            points averaged over ``normal_window`` x ``normal_window`` pixels
            (:func:`stereopipe.grid.grid_normals`); ``"knn"``: Open3D's estimate from the
            ``normal_neighbors`` nearest neighbours; ``"none"`` (or False). Always toward the camera.
        normal_window: odd averaging window of the grid normals in pixels.
        normal_neighbors: neighbours of the k-NN normals.
    """

    name = "pointcloud"

    def __init__(
        self,
        z_range: tuple[float | None, float | None] | None = None,
        min_confidence: float | str | None = None,
        voxel_size: float | None = None,
        outliers: str = "grid",
        max_depth_jump: float = 0.05,
        hole_border: bool = True,
        outlier_neighbors: int = 20,
        outlier_std: float = 2.0,
        normals: str | bool = "grid",
        normal_window: int = 5,
        normal_neighbors: int = 30,
    ) -> None:
        from stereopipe.config import PointCloudConfig

        # the configuration's checks (bounds with their reasons) serve a stage built in Python too
        cfg = PointCloudConfig(z_range=z_range, min_confidence=min_confidence, voxel_size=voxel_size,
                               outliers=outliers, max_depth_jump=max_depth_jump, hole_border=hole_border,
                               outlier_neighbors=outlier_neighbors, outlier_std=outlier_std, normals=normals,
                               normal_window=normal_window, normal_neighbors=normal_neighbors)
        self.z_range = cfg.z_range
        self.min_confidence = cfg.min_confidence
        self.voxel_size = cfg.voxel_size
        self.outliers = cfg.outliers
        self.max_depth_jump = cfg.max_depth_jump
        self.hole_border = cfg.hole_border
        self.outlier_neighbors = cfg.outlier_neighbors
        self.outlier_std = cfg.outlier_std
        self.normals = normals_method(cfg.normals)
        self.normal_window = cfg.normal_window
        self.normal_neighbors = cfg.normal_neighbors

    def __repr__(self) -> str:
        return (
            f"PointCloudStage(z_range={self.z_range}, min_confidence={self.min_confidence}, "
            f"voxel_size={self.voxel_size}, outliers={self.outliers!r}, normals={self.normals!r})"
        )

    def confidence_threshold(self, frame: StereoFrame) -> float | None:
        """The confidence threshold applied to ``frame`` (resolves ``"auto"``)."""
        if self.min_confidence != "auto":
            return self.min_confidence  # type: ignore[return-value]
        advised = (frame.info.get("disparity") or {}).get("cloud_min_confidence")
        return float(advised) if advised is not None else DEFAULT_MIN_CONFIDENCE

    def run(self, frame: StereoFrame) -> StereoFrame:
        if frame.points is None:
            raise ConfigError("the point-cloud stage needs 3-D points: run the depth stage first")
        pts = np.asarray(frame.points)
        if pts.ndim != 3 or pts.shape[2] != 3:
            raise InputError(f"frame.points must be an H x W x 3 grid, got shape {pts.shape}")
        image = frame.rectified_left if frame.rectified_left is not None else frame.left
        if image is not None and image.shape[:2] != pts.shape[:2]:
            raise InputError(f"colour image {image.shape[:2]} and points {pts.shape[:2]} differ in size")
        if image is not None and image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=2)
        mask = finite_points(pts)
        n_valid = int(mask.sum())
        min_conf = self.confidence_threshold(frame)
        if min_conf is not None and frame.confidence is not None:
            mask &= np.nan_to_num(frame.confidence, nan=0.0) >= min_conf
        n_flying = 0
        if self.outliers == "grid":
            flying = flying_pixels(np.where(mask, pts[..., 2], np.nan), self.max_depth_jump, self.hole_border)
            n_flying = int(flying.sum())
            mask &= ~flying
        if self.z_range is not None:
            lo, hi = self.z_range
            with np.errstate(invalid="ignore"):
                if lo is not None:
                    mask &= pts[..., 2] >= lo
                if hi is not None:
                    mask &= pts[..., 2] <= hi
        cloud = points_to_cloud(pts, image, mask)
        n_kept = len(cloud)
        if self.normals == "grid" and n_kept:
            normals = grid_normals(pts, mask, self.max_depth_jump, self.normal_window)[mask]
            # a pixel without a normal (no valid neighbour along a grid axis) gets the ray toward the camera
            lonely = ~np.isfinite(normals).all(axis=1)
            if lonely.any():
                normals[lonely] = unit_rows(-pts[mask][lonely])
            cloud.normals = normals.astype(np.float32, copy=False)
        if self.voxel_size:
            cloud = voxel_down_sample(cloud, self.voxel_size)
        n_voxel = len(cloud)
        statistical = self.outliers == "statistical" and self.outlier_neighbors > 0
        if statistical and len(cloud) > self.outlier_neighbors:
            cloud = cloud.select(statistical_inliers(cloud, self.outlier_neighbors, self.outlier_std))
        if len(cloud) == 0:
            raise EmptyResultError(
                f"the point cloud is empty ({n_valid} valid points, {n_kept} after the confidence, "
                "flying-pixel and depth-range filters): check the disparity, the depth range and min_confidence"
            )
        if self.normals == "knn" and len(cloud) >= 3:
            cloud.normals = knn_normals(cloud, self.normal_neighbors)
        frame.cloud = cloud
        frame.info["pointcloud"] = {
            "points_valid": n_valid,
            "points_after_filters": n_kept,
            "points_after_voxel": n_voxel,
            "points": len(cloud),
            "voxel_size": self.voxel_size,
            "min_confidence": min_conf,
            "outliers": self.outliers,
            "flying_pixels": n_flying if self.outliers == "grid" else None,
            "max_depth_jump": self.max_depth_jump if self.outliers == "grid" else None,
            "outlier_removal": [self.outlier_neighbors, self.outlier_std] if statistical else None,
            "normals": self.normals,
        }
        return frame
