"""MeshStage on generated clouds with known geometry: a sphere cap facing the camera, a plane."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from stereopipe.errors import ConfigError, EmptyResultError
from stereopipe.frame import StereoFrame
from stereopipe.mesh import MeshStage, poisson_mesh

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
    n = np.asarray(mesh.vertex_normals)
    assert np.mean(np.einsum("ij,ij->i", n, -verts) > 0) > 0.95  # consistent, toward the camera
    tri_n = np.asarray(mesh.triangle_normals)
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
    tiny = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.zeros((2, 3))))
    with pytest.raises(EmptyResultError):
        MeshStage()(_frame(tiny))
    with pytest.raises(ConfigError):
        MeshStage()(StereoFrame(left=np.zeros((2, 2, 3), np.uint8), right=np.zeros((2, 2, 3), np.uint8)))
