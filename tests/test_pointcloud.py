"""PointCloudStage: colours, dropping invalid / far / unconfident points, voxels, outliers, normals."""

from __future__ import annotations

import numpy as np
import pytest

from calib.model import StereoCalibration
from stereopipe.depth import DepthStage
from stereopipe.errors import EmptyResultError
from stereopipe.frame import StereoFrame
from stereopipe.geometry import RectifiedGeometry
from stereopipe.pointcloud import PointCloudStage, points_to_cloud

H, W = 60, 80


def _plane_frame(depth_m: float = 5.0) -> StereoFrame:
    """A fronto-parallel plane at ``depth_m`` (beyond Open3D's 3 m RGBD cut-off), red left half."""
    f, baseline = 100.0, 0.2
    K = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])
    calib = StereoCalibration(K, np.zeros(5), K, np.zeros(5), np.eye(3), [-baseline, 0, 0], (W, H))
    g = RectifiedGeometry.from_rectified_calibration(calib)
    img = np.zeros((H, W, 3), np.uint8)
    img[:, : W // 2] = (255, 0, 0)
    img[:, W // 2 :] = (0, 0, 255)
    frame = StereoFrame(left=img, right=img.copy(), geometry=g)
    frame.disparity = np.full((H, W), f * baseline / depth_m, np.float32)
    frame.disparity[:5] = np.nan  # invalid rows
    frame.confidence = np.ones((H, W), np.float32)
    frame.confidence[:, -10:] = 0.1
    return DepthStage()(frame)


def test_colours_depth_and_invalid_points() -> None:
    frame = PointCloudStage(outlier_neighbors=0)(_plane_frame())
    cloud = frame.cloud
    pts, cols = np.asarray(cloud.points), np.asarray(cloud.colors)
    assert len(pts) == (H - 5) * W  # NaN rows dropped, everything else kept
    np.testing.assert_allclose(pts[:, 2], 5.0, rtol=1e-5)  # 5 m: not cut at 3 m
    red = pts[:, 0] < -0.01
    assert np.allclose(cols[red], [1, 0, 0]) and np.allclose(cols[pts[:, 0] > 0.01], [0, 0, 1])
    normals = np.asarray(cloud.normals)
    assert np.all(np.einsum("ij,ij->i", normals, -pts) > 0)  # toward the camera
    assert np.allclose(np.abs(normals[:, 2]), 1, atol=1e-3)


def test_range_confidence_voxel_and_outliers() -> None:
    frame = _plane_frame()
    n_conf = len(PointCloudStage(min_confidence=0.5, outlier_neighbors=0)(frame).cloud.points)
    assert n_conf == (H - 5) * (W - 10)
    n_vox = len(PointCloudStage(voxel_size=0.2, outlier_neighbors=0)(frame).cloud.points)
    assert n_vox < (H - 5) * W / 10
    frame.points[10, 10] = (0.0, 0.0, 1.0)  # a stray point far off the plane
    out = PointCloudStage(outlier_neighbors=10, outlier_std=2.0)(frame)
    assert np.asarray(out.cloud.points)[:, 2].min() > 4.9 and out.info["pointcloud"]["points"] < (H - 5) * W
    with pytest.raises(EmptyResultError):
        PointCloudStage(z_range=(0.5, 3.0))(_plane_frame())  # everything is at 5 m
    assert len(PointCloudStage(z_range=(4.0, 6.0))(_plane_frame()).cloud.points) > 0


def test_points_to_cloud_masks_and_float_colours() -> None:
    pts = np.array([[0, 0, 1.0], [np.nan, 0, 1], [1, 1, 2]])
    cloud = points_to_cloud(pts, np.array([[0.5, 0.5, 0.5]] * 3), np.array([True, True, False]))
    assert len(cloud.points) == 1 and np.allclose(cloud.colors[0], 0.5)
