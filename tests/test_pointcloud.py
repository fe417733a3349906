"""PointCloudStage: colours, dropping invalid / far / unconfident points, voxels, outliers, normals; on a real scene."""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest
from conftest import data_path

from calib.model import StereoCalibration
from stereopipe.config import PointCloudConfig
from stereopipe.depth import DepthStage
from stereopipe.errors import ConfigError, EmptyResultError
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


@pytest.mark.parametrize("normals", ["grid", "knn"])
def test_colours_depth_and_invalid_points(normals: str) -> None:
    frame = PointCloudStage(outliers="none", normals=normals)(_plane_frame())
    cloud = frame.cloud
    pts, cols = np.asarray(cloud.points), np.asarray(cloud.colors)
    assert len(pts) == (H - 5) * W  # NaN rows dropped, everything else kept
    np.testing.assert_allclose(pts[:, 2], 5.0, rtol=1e-5)  # 5 m: not cut at 3 m
    assert pts.dtype == np.float32 and cols.dtype == np.uint8  # plain numpy data, no Open3D
    red = pts[:, 0] < -0.01
    assert (cols[red] == [255, 0, 0]).all() and (cols[pts[:, 0] > 0.01] == [0, 0, 255]).all()
    normals = np.asarray(cloud.normals)
    assert np.all(np.einsum("ij,ij->i", normals, -pts) > 0)  # toward the camera
    assert np.allclose(np.abs(normals[:, 2]), 1, atol=1e-3)


def test_range_confidence_voxel_and_statistical_outliers() -> None:
    frame = _plane_frame()
    n_conf = len(PointCloudStage(min_confidence=0.5, outliers="none")(frame).cloud.points)
    assert n_conf == (H - 5) * (W - 10)
    vox = PointCloudStage(voxel_size=0.2, outliers="none")(frame).cloud
    assert len(vox.points) < (H - 5) * W / 10
    np.testing.assert_allclose(np.linalg.norm(np.asarray(vox.normals), axis=1), 1.0, rtol=1e-6)
    frame.points[10, 10] = (0.0, 0.0, 1.0)  # a stray point far off the plane
    out = PointCloudStage(outliers="statistical", outlier_neighbors=10, outlier_std=2.0)(frame)
    assert np.asarray(out.cloud.points)[:, 2].min() > 4.9 and out.info["pointcloud"]["points"] < (H - 5) * W
    assert out.info["pointcloud"]["outlier_removal"] == [10, 2.0]
    with pytest.raises(EmptyResultError):
        PointCloudStage(z_range=(0.5, 3.0))(_plane_frame())  # everything is at 5 m
    assert len(PointCloudStage(z_range=(4.0, 6.0))(_plane_frame()).cloud.points) > 0


def test_grid_outliers_drop_a_stray_point_and_the_border_of_holes() -> None:
    frame = _plane_frame()
    frame.points[10, 10] = (0.0, 0.0, 1.0)  # a stray point far off the plane
    out = PointCloudStage()(frame)  # outliers="grid", hole_border=True, grid normals
    pts = np.asarray(out.cloud.points)
    assert pts[:, 2].min() > 4.9
    # the stray point and its 8 neighbours (each has a jump to it), and row 5 beside the NaN rows
    assert len(pts) == (H - 6) * W - 9 and out.info["pointcloud"]["flying_pixels"] == W + 9
    kept = PointCloudStage(hole_border=False)(_plane_frame())
    assert len(kept.cloud.points) == (H - 5) * W
    assert out.info["pointcloud"]["normals"] == "grid" and out.info["pointcloud"]["outliers"] == "grid"


def test_normal_and_outlier_options() -> None:
    assert PointCloudStage(normals=True).normals == "grid" and PointCloudStage(normals=False).normals == "none"
    assert not PointCloudStage(normals="none")(_plane_frame()).cloud.has_normals()
    with pytest.raises(ConfigError, match="normals"):
        PointCloudStage(normals="pca")
    with pytest.raises(ConfigError, match="outliers"):
        PointCloudStage(outliers="median")
    with pytest.raises(ConfigError, match="max_depth_jump"):
        PointCloudStage(max_depth_jump=0)
    with pytest.raises(ConfigError, match="normal_window"):
        PointCloudStage(normal_window=4)
    cfg = PointCloudConfig(normals=True, outliers="Statistical")
    assert cfg.normals == "grid" and cfg.outliers == "statistical"
    assert PointCloudConfig(normals=False).normals == "none"
    with pytest.raises(ConfigError, match="pointcloud.normals: expected one of grid, knn, none"):
        PointCloudConfig(normals="pca")
    # every config field is an argument of the stage
    assert {f.name for f in dataclasses.fields(PointCloudConfig)} <= set(inspect.signature(PointCloudStage).parameters)


def test_points_to_cloud_masks_and_float_colours() -> None:
    pts = np.array([[0, 0, 1.0], [np.nan, 0, 1], [1, 1, 2]])
    cloud = points_to_cloud(pts, np.array([[0.5, 0.5, 0.5]] * 3), np.array([True, True, False]))
    assert len(cloud.points) == 1 and (cloud.colors[0] == 128).all()  # floats in [0, 1] -> uint8


# --------------------------------------------------------------------------------- real scene

def _middlebury_frame(scene: str):
    """The default SGM pipeline's frame of a Middlebury 2014-Q scene (with its cloud), and the GT depth."""
    from calib import load_calibration
    from calib.formats.middlebury import parse_values
    from cfpnet.data.disparity_io import read_pfm
    from stereopipe import Pipeline, read_image

    folder = data_path("middlebury2014_q", scene)
    vals = parse_values((folder / "calib.txt").read_text(), str(folder / "calib.txt"))
    gt = read_pfm(folder / "disp0GT.pfm")
    gt_z = vals["baseline"] * vals["cam0"][0, 0] / (gt + vals["doffs"]) / 1000.0  # mm -> m
    frame = StereoFrame(read_image(folder / "im0.png"), read_image(folder / "im1.png"),
                        load_calibration(folder / "calib.txt"), name=scene)
    return Pipeline.default(method="sgm")(frame), gt_z


def relative_depth_errors(frame: StereoFrame, gt_z: np.ndarray, points: np.ndarray) -> np.ndarray:
    """|z / z_gt - 1| of the ``points`` (N x 3, taken from the frame's grid) that have ground truth."""
    from stereopipe.cloud import PointCloud
    from stereopipe.mesh import cloud_on_grid

    pix, rows = cloud_on_grid(frame.points, PointCloud(points))
    assert len(pix) == len(points)  # every point is found on the grid
    z_gt = gt_z.reshape(-1)[pix]
    has = np.isfinite(z_gt)
    return np.abs(points[rows[has], 2] / z_gt[has] - 1)


def test_default_cloud_of_a_real_scene_is_accurate_and_no_worse_than_open3d_filtering() -> None:
    """Teddy (Middlebury 2014-Q), default SGM pipeline. Measured 2026-12-15: grid cloud median 0.26 %,
    2.3 % of points > 5 % off; k-NN normals + statistical outlier removal 3.1 % off."""
    frame, gt_z = _middlebury_frame("Teddy")
    assert frame.info["pointcloud"]["outliers"] == "grid"
    err = relative_depth_errors(frame, gt_z, np.asarray(frame.cloud.points))
    assert len(err) > 0.6 * np.isfinite(gt_z).sum()  # coverage of the ground-truth pixels
    assert np.median(err) < 0.006
    assert np.mean(err > 0.05) < 0.035
    normals = np.asarray(frame.cloud.normals)
    assert np.all(np.einsum("ij,ij->i", normals, -np.asarray(frame.cloud.points)) > 0)  # toward the camera
    before = PointCloudStage(min_confidence=0.01, outliers="statistical", normals="knn")(frame)
    err_before = relative_depth_errors(before, gt_z, np.asarray(before.cloud.points))
    assert np.mean(err > 0.05) <= np.mean(err_before > 0.05)
