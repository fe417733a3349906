"""Exporters: every format written through atomic_path and read back (Open3D, our readers, cv2)."""

from __future__ import annotations

import cv2
import numpy as np
import open3d as o3d
import pytest

from cfpnet.data.disparity_io import read_disparity
from stereopipe.errors import ConfigError
from stereopipe.export import (
    read_cloud,
    read_depth,
    read_image,
    read_mesh,
    write_cloud,
    write_depth,
    write_disparity,
    write_disparity_preview,
    write_image,
    write_mesh,
)
from stereopipe.preview import colorize_disparity


@pytest.fixture
def cloud() -> o3d.geometry.PointCloud:
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, (500, 3)) + [0, 0, 4]
    c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    c.colors = o3d.utility.Vector3dVector(rng.uniform(0, 1, (500, 3)))
    c.normals = o3d.utility.Vector3dVector(np.tile([0, 0, -1.0], (500, 1)))
    return c


@pytest.fixture
def mesh() -> o3d.geometry.TriangleMesh:
    m = o3d.geometry.TriangleMesh.create_sphere(radius=0.5, resolution=10)
    m.compute_vertex_normals()
    m.vertex_colors = o3d.utility.Vector3dVector(np.tile([1.0, 0, 0], (len(m.vertices), 1)))
    return m


@pytest.mark.parametrize(
    "name,ascii", [("c.ply", False), ("c.ply", True), ("c.pcd", False), ("c.xyz", False)]
)
def test_cloud_round_trip(tmp_path, cloud, name: str, ascii: bool) -> None:
    path = write_cloud(cloud, tmp_path / name, ascii=ascii)
    back = read_cloud(path)  # a stereopipe.cloud.PointCloud (read through Open3D)
    np.testing.assert_allclose(back.points, np.asarray(cloud.points), atol=1e-5)
    if name.endswith(".ply"):
        head = path.read_bytes()[:300]
        assert (b"format ascii" in head) == ascii and (b"binary_little_endian" in head) == (not ascii)
    if not name.endswith(".xyz"):
        np.testing.assert_allclose(back.colors / 255.0, np.asarray(cloud.colors), atol=0.5 / 255 + 1e-9)
    assert [p.name for p in tmp_path.iterdir()] == [name]  # no temporary file left behind


@pytest.mark.parametrize("name", ["m.ply", "m.obj", "m.glb"])
def test_mesh_round_trip(tmp_path, mesh, name: str) -> None:
    back = read_mesh(write_mesh(mesh, tmp_path / name))
    assert len(back.triangles) == len(mesh.triangles)
    flip = [1, -1, -1] if name.endswith(".glb") else [1, 1, 1]  # glTF is y up: (x, -y, -z)
    got = np.sort(np.round(back.vertices * flip, 4), axis=0)
    want = np.sort(np.round(np.asarray(mesh.vertices), 4), axis=0)
    np.testing.assert_allclose(got, want, atol=2e-4)


def test_disparity_round_trip(tmp_path) -> None:
    rng = np.random.default_rng(2)
    d = rng.uniform(0.5, 200, (30, 40)).astype(np.float32)
    d[3, 4] = np.nan
    back = read_disparity(write_disparity(d, tmp_path / "d.pfm"))
    np.testing.assert_array_equal(back, d)  # exact, NaN included
    kitti = read_disparity(write_disparity(d, tmp_path / "d.png"))
    assert cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    assert np.isnan(kitti[3, 4]) and np.nanmax(np.abs(kitti - d)) <= 0.5 / 256 + 1e-6


def test_depth_round_trip(tmp_path) -> None:
    z = np.linspace(0.3, 70.0, 600, dtype=np.float32).reshape(20, 30)
    z[0, 0] = np.nan
    np.testing.assert_array_equal(read_depth(write_depth(z, tmp_path / "z.npy")), z)
    mm = read_depth(write_depth(z, tmp_path / "z.png"))
    raw = cv2.imread(str(tmp_path / "z.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw[0, 0] == 0
    near = np.isfinite(z) & (z <= 65.535)
    assert np.max(np.abs(mm[near] - z[near])) <= 0.0005 + 1e-6  # millimetre rounding
    assert np.isnan(mm[z > 65.535]).all() and np.isnan(mm[0, 0])  # beyond uint16 mm: 0 = invalid


def test_images_and_preview(tmp_path) -> None:
    img = np.zeros((10, 12, 3), np.uint8)
    img[..., 0] = 255  # red in RGB
    write_image(img, tmp_path / "r.png")
    assert tuple(cv2.imread(str(tmp_path / "r.png"))[0, 0]) == (0, 0, 255)  # BGR on disk
    np.testing.assert_array_equal(read_image(tmp_path / "r.png"), img)
    d = np.tile(np.linspace(0, 50, 12, dtype=np.float32), (10, 1))
    d[0, 0] = np.nan
    prev = colorize_disparity(d)
    assert prev.shape == (10, 12, 3) and prev.dtype == np.uint8 and tuple(prev[0, 0]) == (0, 0, 0)
    assert prev[5, -1, 0] > prev[5, -1, 2] and prev[5, 1, 2] > prev[5, 1, 0]  # near = red, far = blue
    write_disparity_preview(d, tmp_path / "p.png")
    np.testing.assert_array_equal(read_image(tmp_path / "p.png"), prev)


def test_unknown_extension_is_a_clear_error_and_writes_nothing(tmp_path, cloud, mesh) -> None:
    for call, what in [
        (lambda: write_cloud(cloud, tmp_path / "c.stl"), "point cloud"),
        (lambda: write_mesh(mesh, tmp_path / "m.pcd"), "mesh"),
        (lambda: write_disparity(np.zeros((2, 2)), tmp_path / "d.jpg"), "disparity"),
        (lambda: write_depth(np.zeros((2, 2)), tmp_path / "z"), "depth"),
    ]:
        with pytest.raises(ConfigError, match=what) as exc:
            call()
        assert "supported" in str(exc.value)
    assert list(tmp_path.iterdir()) == []


def test_failed_write_leaves_no_partial_file(tmp_path, monkeypatch) -> None:
    target = tmp_path / "z.png"
    target.write_bytes(b"old")
    monkeypatch.setattr(cv2, "imwrite", lambda *a, **k: False)
    with pytest.raises(Exception, match="could not write"):
        write_depth(np.ones((2, 2), np.float32), target)
    assert target.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["z.png"]
