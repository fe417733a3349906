"""Output formats other tools read (issue 12.2): clouds and meshes as Open3D reads them, the rectified
geometry as OpenCV FileStorage, ROS camera_info and Open3D's PinholeCameraIntrinsic, and the CLI flags."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest
from scipy.spatial import cKDTree

from calib.io import load_calibration
from calib.model import StereoCalibration
from stereopipe.cloud import PointCloud, TriangleMesh
from stereopipe.config import CLOUD_FORMATS, MESH_FORMATS, ProcessConfig
from stereopipe.errors import ConfigError
from stereopipe.export import CLOUD_SUFFIXES, MESH_SUFFIXES, write_cloud, write_mesh
from stereopipe.export.geometry import write_camera_info, write_pinhole_intrinsic, write_rectification_yml
from stereopipe.rectify import Rectifier
from tests.conftest import EXAMPLE


@pytest.fixture
def cloud() -> PointCloud:
    rng = np.random.default_rng(3)
    n = 2000
    normals = rng.normal(size=(n, 3))
    return PointCloud(rng.uniform(-1, 1, (n, 3)) + [0, 0, 4], rng.integers(0, 256, (n, 3)).astype(np.uint8),
                      normals / np.linalg.norm(normals, axis=1, keepdims=True))


@pytest.fixture
def mesh() -> TriangleMesh:
    sphere = o3d.geometry.TriangleMesh.create_sphere(radius=0.5, resolution=12)
    m = TriangleMesh(np.asarray(sphere.vertices) + [0, 0, 3], np.asarray(sphere.triangles))
    m.colors = np.random.default_rng(4).integers(0, 256, (len(m.vertices), 3)).astype(np.uint8)
    m.compute_vertex_normals()
    return m


def _uint8(colors: np.ndarray) -> np.ndarray:
    return np.rint(np.asarray(colors) * 255).astype(np.uint8)


@pytest.mark.parametrize("name,ascii", [("c.ply", False), ("c.ply", True), ("c.pcd", False), ("c.pcd", True),
                                        ("c.xyz", False)])
def test_open3d_reads_every_cloud_format_identically(tmp_path, cloud, name: str, ascii: bool) -> None:
    back = o3d.io.read_point_cloud(str(write_cloud(cloud, tmp_path / name, ascii=ascii)))
    pts = np.asarray(back.points)
    # float32 data: binary files give exactly those values, text ones (9 digits) the same float32
    np.testing.assert_array_equal(pts.astype(np.float32), cloud.points)
    if not ascii and not name.endswith(".xyz"):  # XYZ is text
        np.testing.assert_array_equal(pts, cloud.points.astype(np.float64))
    if name.endswith(".xyz"):
        return
    np.testing.assert_array_equal(_uint8(back.colors), cloud.colors)
    np.testing.assert_array_equal(np.asarray(back.normals).astype(np.float32), cloud.normals)


def test_ply_is_float32_and_half_the_size_of_doubles(tmp_path, cloud) -> None:
    ours = write_cloud(cloud, tmp_path / "ours.ply")
    head = ours.read_bytes()[:600]
    assert b"property float x" in head and b"property double" not in head and b"binary_little_endian" in head
    o3d.io.write_point_cloud(str(tmp_path / "o3d.ply"), cloud.to_open3d())  # Open3D writes doubles
    n = len(cloud)
    assert ours.stat().st_size - n * (12 + 12 + 3) < 1000  # xyz, normals float32 + rgb uint8, plus header
    assert (tmp_path / "o3d.ply").stat().st_size > 1.8 * ours.stat().st_size


def _matched(ours: np.ndarray, theirs: np.ndarray) -> np.ndarray:
    """Index into ``ours`` of each row of ``theirs`` (readers may reorder vertices); checks the match."""
    dist, index = cKDTree(ours).query(theirs)
    assert dist.max() < 1e-6 and len(set(index.tolist())) == len(index)
    return index


@pytest.mark.parametrize("name", ["m.ply", "m.obj", "m.glb"])
def test_open3d_reads_every_mesh_format_identically(tmp_path, mesh, name: str) -> None:
    back = o3d.io.read_triangle_mesh(str(write_mesh(mesh, tmp_path / name)))
    flip = np.array([1, -1, -1]) if name.endswith(".glb") else np.ones(3)  # glTF: y up, z toward the viewer
    verts = np.asarray(back.vertices) * flip  # back in the camera frame
    if name.endswith(".ply"):  # PLY keeps the vertex order and float32 values exactly
        np.testing.assert_array_equal(verts.astype(np.float32), mesh.vertices)
    index = _matched(mesh.vertices, verts)
    np.testing.assert_array_equal(index[np.asarray(back.triangles)], mesh.triangles)  # same triangles, winding
    np.testing.assert_array_equal(_uint8(back.vertex_colors), mesh.colors[index])
    np.testing.assert_allclose(np.asarray(back.vertex_normals) * flip, mesh.normals[index], atol=1e-6)


def test_glb_is_y_up_with_the_camera_frame_negated_in_y_and_z(tmp_path, mesh) -> None:
    path = write_mesh(mesh, tmp_path / "m.glb")
    raw = path.read_bytes()
    n = int.from_bytes(raw[12:16], "little")
    gltf = json.loads(raw[20 : 20 + n])
    assert "y up" in gltf["asset"]["extras"]["axes"]
    position = gltf["accessors"][gltf["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    # the mesh is 3 m in front of the camera (z > 0): in glTF it lies at negative z, seen from +z
    np.testing.assert_allclose(position["max"][2], -mesh.vertices[:, 2].min(), rtol=1e-6)
    np.testing.assert_allclose(position["min"][1], -mesh.vertices[:, 1].max(), rtol=1e-6)
    back = o3d.io.read_triangle_mesh(str(path))
    assert np.asarray(back.vertices)[:, 2].max() < 0


def test_format_choices_match_the_writers() -> None:
    assert CLOUD_FORMATS == tuple(s[1:] for s in CLOUD_SUFFIXES)
    assert MESH_FORMATS == tuple(s[1:] for s in MESH_SUFFIXES)
    assert ProcessConfig(cloud_format="PCD").cloud_format == "pcd"
    with pytest.raises(ConfigError, match="process.cloud_format: expected one of ply, pcd, xyz"):
        ProcessConfig(cloud_format="las")
    with pytest.raises(ConfigError, match="process.mesh_format: expected one of ply, obj, glb"):
        ProcessConfig(mesh_format="stl")
    cfg = ProcessConfig.from_dict({"stages": ["rectify", "disparity", "depth", "pointcloud"], "mesh_format": "obj"})
    assert cfg.mesh_format == "obj"


# ------------------------------------------------------------------------- the rectified geometry


def _distorted_rig() -> StereoCalibration:
    K1 = np.array([[610.0, 0, 322.5], [0, 608.0, 236.0], [0, 0, 1]])
    K2 = np.array([[605.0, 0, 318.0], [0, 604.0, 241.0], [0, 0, 1]])
    r = 0.012
    R = np.array([[np.cos(r), 0, np.sin(r)], [0, 1, 0], [-np.sin(r), 0, np.cos(r)]])
    return StereoCalibration(K1, [-0.2, 0.05, 1e-3, -5e-4, 0.0], K2, [-0.18, 0.04, 0, 0, 0.0], R,
                             [-0.12, 0.001, 0.002], (640, 480), source="test rig")


def test_rectification_yml_reads_back_in_opencv_as_the_geometry(tmp_path) -> None:
    g = Rectifier().geometry(_distorted_rig())
    path = write_rectification_yml(g, tmp_path / "rectification.yml")
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        for name in ("R1", "R2", "P1", "P2", "Q"):
            np.testing.assert_array_equal(fs.getNode(name).mat(), getattr(g, name))
        assert (int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real())) == g.image_size
        assert fs.getNode("baseline").real() == g.baseline and fs.getNode("focal").real() == g.focal
        assert fs.getNode("doffs").real() == g.doffs and fs.getNode("vertical").real() == 0
    finally:
        fs.release()
    assert g.baseline == pytest.approx(0.12, rel=0.01)


def test_camera_info_pair_parses_with_the_ros_reader_into_the_rectified_rig(tmp_path) -> None:
    g = Rectifier().geometry(_distorted_rig())
    left = write_camera_info(g, 0, tmp_path / "camera_info_left.yaml")
    write_camera_info(g, 1, tmp_path / "camera_info_right.yaml")
    rig = load_calibration(left)  # the project's ROS camera_info reader finds the right one by name
    assert rig.is_rectified and rig.image_size == g.image_size
    np.testing.assert_allclose(rig.K1, g.P1[:, :3], rtol=1e-12)
    np.testing.assert_allclose(rig.K2, g.P2[:, :3], rtol=1e-12)
    assert rig.baseline == pytest.approx(g.baseline, rel=1e-12)
    # its pass-through geometry is the frame's rectified geometry
    back = Rectifier().geometry(rig)
    np.testing.assert_allclose(back.P2, g.P2, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(back.Q, g.Q, rtol=1e-12, atol=1e-12)


def test_pinhole_intrinsic_json_loads_in_open3d(tmp_path) -> None:
    g = Rectifier().geometry(_distorted_rig())
    intr = o3d.io.read_pinhole_camera_intrinsic(str(write_pinhole_intrinsic(g, tmp_path / "i.json")))
    assert (intr.width, intr.height) == g.image_size
    np.testing.assert_allclose(intr.intrinsic_matrix, g.P1[:, :3], rtol=1e-12)


# --------------------------------------------------------------------------------- from the CLI


def test_process_writes_the_chosen_formats_and_the_geometry_files(tmp_path) -> None:
    out = tmp_path / "out"
    res = subprocess.run(
        [sys.executable, "-m", "stereopipe", "process", EXAMPLE / "calib.txt", EXAMPLE / "im0.png",
         EXAMPLE / "im1.png", "-o", out, "--method", "sgm", "--cloud-format", "pcd", "--mesh-format", "glb"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    names = {p.name for p in out.iterdir()}
    assert {"cloud.pcd", "mesh.glb", "rectification.yml", "camera_info_left.yaml", "camera_info_right.yaml",
            "camera_intrinsic.json"} <= names  # --mesh-format implies --mesh
    assert "cloud.ply" not in names and "mesh.ply" not in names
    cloud = o3d.io.read_point_cloud(str(out / "cloud.pcd"))
    pts = np.asarray(cloud.points)
    # the intrinsic JSON and depth.npy give the cloud back: each point lies on its pixel's ray at its depth
    intr = o3d.io.read_pinhole_camera_intrinsic(str(out / "camera_intrinsic.json"))
    depth = np.load(out / "depth.npy")
    image = o3d.geometry.Image(np.nan_to_num(depth, nan=0.0).astype(np.float32))
    grid = o3d.geometry.PointCloud.create_from_depth_image(image, intr, depth_scale=1.0, depth_trunc=1e6,
                                                           project_valid_depth_only=False)
    grid_pts = np.asarray(grid.points).reshape(depth.shape[0], depth.shape[1], 3)
    K = intr.intrinsic_matrix
    u = np.rint(K[0, 0] * pts[:, 0] / pts[:, 2] + K[0, 2]).astype(int)
    v = np.rint(K[1, 1] * pts[:, 1] / pts[:, 2] + K[1, 2]).astype(int)
    np.testing.assert_allclose(grid_pts[v, u], pts, rtol=1e-5, atol=1e-6)
    # the camera_info pair is the rig the depth came from
    rig = load_calibration(out / "camera_info_left.yaml")
    teddy = load_calibration(EXAMPLE / "calib.txt")
    assert rig.baseline == pytest.approx(teddy.baseline) and np.allclose(rig.K1, teddy.K1)
    fs = cv2.FileStorage(str(out / "rectification.yml"), cv2.FILE_STORAGE_READ)
    np.testing.assert_allclose(fs.getNode("Q").mat(), Rectifier().geometry(teddy).Q)
    fs.release()
    glb = o3d.io.read_triangle_mesh(str(out / "mesh.glb"))
    assert len(glb.triangles) > 10_000 and np.asarray(glb.vertices)[:, 2].max() < 0  # y up: in front is -z


def test_bad_format_flag_is_a_usage_error(tmp_path) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "stereopipe", "process", EXAMPLE / "calib.txt", EXAMPLE / "im0.png",
         EXAMPLE / "im1.png", "-o", tmp_path / "out", "--cloud-format", "las"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert res.returncode == 2 and "las" in res.stderr and not (tmp_path / "out").exists()


def test_ascii_pcd_and_ply_mesh_from_a_config(tmp_path: Path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text("stages: [rectify, {disparity: {method: sgm}}, depth, pointcloud, mesh]\n"
                   "cloud_format: xyz\nmesh_format: obj\n")
    res = subprocess.run(
        [sys.executable, "-m", "stereopipe", "process", EXAMPLE / "calib.txt", EXAMPLE / "im0.png",
         EXAMPLE / "im1.png", "-o", tmp_path / "out", "--config", cfg],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    xyz = np.loadtxt(tmp_path / "out" / "cloud.xyz")
    assert xyz.shape[1] == 3 and len(xyz) == json.loads((tmp_path / "out" / "report.json").read_text())["cloud_points"]
    assert len(o3d.io.read_triangle_mesh(str(tmp_path / "out" / "mesh.obj")).triangles) > 10_000
