"""MeshStage on generated geometry (a sphere cap facing the camera, planes, a depth step) and a real scene."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from calib.model import StereoCalibration
from stereopipe.depth import DepthStage
from stereopipe.errors import ConfigError, EmptyResultError
from stereopipe.frame import StereoFrame
from stereopipe.geometry import RectifiedGeometry
from stereopipe.mesh import MeshStage, cloud_on_grid, poisson_mesh
from stereopipe.pointcloud import PointCloudStage

CENTRE, RADIUS = np.array([0.0, 0.0, 3.0]), 1.0


def _cap_cloud(n: int = 6000, seed: int = 0) -> o3d.geometry.PointCloud:
    """Points on the camera-facing half of a sphere (what a depth map sees), normals toward the camera."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v[:, 2] = -np.abs(v[:, 2])  # z < 0 side of the centre faces the camera at the origin
    v = v[v[:, 2] < -0.3]
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(CENTRE + RADIUS * v))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
    cloud.orient_normals_towards_camera_location(np.zeros(3))
    return cloud


def _frame(cloud) -> StereoFrame:
    img = np.zeros((2, 2, 3), np.uint8)
    return StereoFrame(left=img, right=img, cloud=cloud)


@pytest.mark.parametrize("method", ["poisson", "ball_pivoting"])
def test_mesh_lies_on_the_sphere_and_faces_the_camera(method: str) -> None:
    frame = MeshStage(method=method, poisson_depth=7)(_frame(_cap_cloud()))
    mesh = frame.mesh
    verts = np.asarray(mesh.vertices)
    assert len(mesh.triangles) > 1000
    dist = np.abs(np.linalg.norm(verts - CENTRE, axis=1) - RADIUS)
    assert np.median(dist) < 0.01 and np.percentile(dist, 99) < 0.05
    n = mesh.normals
    assert np.mean(np.einsum("ij,ij->i", n, -verts) > 0) > 0.95  # consistent, toward the camera
    tri_n = mesh.triangle_normals
    outward = np.asarray(mesh.vertices)[np.asarray(mesh.triangles)].mean(axis=1) - CENTRE
    assert np.mean(np.einsum("ij,ij->i", tri_n, outward) > 0) > 0.95  # winding agrees everywhere
    assert frame.info["mesh"]["triangles"] == len(mesh.triangles)


def test_poisson_density_trimming_removes_unsupported_surface() -> None:
    """Without the bounding-box crop, Poisson closes the open cap far from the data; trimming removes it."""
    cloud = _cap_cloud()

    def off_surface(quantile: float) -> tuple[int, float]:
        mesh = poisson_mesh(cloud, depth=7, density_quantile=quantile, crop=False)
        d = np.abs(np.linalg.norm(np.asarray(mesh.vertices) - CENTRE, axis=1) - RADIUS)
        return len(mesh.vertices), float(np.mean(d > 0.05))

    n0, off0 = off_surface(0.0)
    n1, off1 = off_surface(0.2)
    assert off0 > 0.02 and off1 < 0.2 * off0 and n1 < n0


def test_mesh_errors() -> None:
    with pytest.raises(ConfigError):
        MeshStage(method="marching")
    with pytest.raises(ConfigError, match="max_edge"):
        MeshStage(max_edge=0)
    tiny = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.zeros((2, 3))))
    with pytest.raises(EmptyResultError):
        MeshStage()(_frame(tiny))
    with pytest.raises(ConfigError):
        MeshStage()(StereoFrame(left=np.zeros((2, 2, 3), np.uint8), right=np.zeros((2, 2, 3), np.uint8)))


# ------------------------------------------------------------------------------- grid meshes

H, W, F, BASELINE = 40, 60, 100.0, 0.2


def _step_frame() -> StereoFrame:
    """Depth stage output of a rig seeing a plane at 2 m (left half) in front of one at 4 m, RGB halves."""
    K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])
    calib = StereoCalibration(K, np.zeros(5), K, np.zeros(5), np.eye(3), [-BASELINE, 0, 0], (W, H))
    img = np.zeros((H, W, 3), np.uint8)
    img[:, : W // 2] = (255, 0, 0)
    img[:, W // 2 :] = (0, 0, 255)
    frame = StereoFrame(left=img, right=img.copy(), geometry=RectifiedGeometry.from_rectified_calibration(calib))
    frame.disparity = np.full((H, W), F * BASELINE / 4.0, np.float32)
    frame.disparity[:, : W // 2] = F * BASELINE / 2.0
    frame.confidence = np.ones((H, W), np.float32)
    return DepthStage()(frame)


@pytest.mark.parametrize("outliers", ["grid", "none"])
def test_grid_mesh_of_a_depth_step_has_no_bridging_triangles(outliers: str) -> None:
    frame = PointCloudStage(outliers=outliers)(_step_frame())
    frame = MeshStage()(frame)  # the default: grid
    mesh = frame.mesh
    assert frame.info["mesh"]["method"] == "grid" and not frame.warnings
    v, t = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    z = v[t][..., 2]
    assert (z.max(axis=1) / z.min(axis=1) - 1 < 0.05).all()  # no triangle spans the 2 m -> 4 m step
    dropped = 1 if outliers == "grid" else 0  # the flying-pixel column each side of the step
    cols = W // 2 - dropped  # pixel columns of each plane in the cloud
    assert len(t) == 2 * 2 * (H - 1) * (cols - 1)
    # colours from the left image, normals toward the camera
    red = v[:, 0] < 0
    assert (mesh.colors[red] == [255, 0, 0]).all() and (mesh.colors[~red] == [0, 0, 255]).all()
    assert np.all(np.einsum("ij,ij->i", mesh.triangle_normals, -v[t].mean(axis=1)) > 0)
    assert np.all(np.einsum("ij,ij->i", mesh.normals, -v) > 0)


def test_grid_mesh_follows_the_cloud_and_falls_back_to_poisson_for_other_clouds() -> None:
    frame = PointCloudStage(outliers="none")(_step_frame())
    pix, rows = cloud_on_grid(frame.points, frame.cloud)
    assert len(pix) == H * W and np.array_equal(np.asarray(frame.cloud.points)[rows],
                                                frame.points.reshape(-1, 3)[pix])
    # a cloud with points removed: only the remaining pixels are meshed
    keep = np.flatnonzero(np.asarray(frame.cloud.points)[:, 1] < 0)  # the upper half of the image
    frame.cloud = frame.cloud.select(keep)
    mesh = MeshStage()(frame).mesh
    assert len(mesh.vertices) == len(keep) and np.asarray(mesh.vertices)[:, 1].max() < 0
    # a voxel down-sampled cloud is not the grid: Poisson, with a warning
    frame = PointCloudStage(voxel_size=0.05)(_step_frame())
    frame = MeshStage(poisson_depth=6)(frame)
    assert frame.info["mesh"]["method"] == "poisson" and "Poisson instead of the grid" in frame.warnings[-1]
    # a cloud without a grid behind it (a fused cloud, say)
    cloud_only = _frame(_cap_cloud())
    assert MeshStage(poisson_depth=6)(cloud_only).info["mesh"]["method"] == "poisson"


def test_default_mesh_of_a_real_scene_is_accurate() -> None:
    """Teddy (Middlebury 2014-Q), default SGM pipeline + grid mesh. Measured 2026-12-15: median vertex
    depth error 0.26 %, 2.2 % of vertices > 5 % off, no triangle across a > 5 % depth jump."""
    from test_pointcloud import _middlebury_frame, relative_depth_errors

    frame, gt_z = _middlebury_frame("Teddy")
    frame = MeshStage()(frame)
    mesh = frame.mesh
    assert frame.info["mesh"]["method"] == "grid" and len(mesh.triangles) > 100_000
    v, t = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    err = relative_depth_errors(frame, gt_z, v)
    assert np.median(err) < 0.006 and np.mean(err > 0.05) < 0.035
    z = v[t][..., 2]
    assert (z.max(axis=1) / z.min(axis=1) - 1 <= 0.05 + 1e-6).all()
    assert mesh.to_open3d().is_edge_manifold()
    n = mesh.triangle_normals
    assert np.all(np.einsum("ij,ij->i", n, -v[t].mean(axis=1)) > 0)  # every triangle faces the camera
