"""Surface meshes from oriented point clouds with Open3D: Poisson (density-trimmed) or ball pivoting.

Both methods need normals; clouds from :class:`stereopipe.pointcloud.PointCloudStage` carry normals
oriented toward the camera, so the mesh faces the camera too. After reconstruction the triangle
winding is made consistent (``orient_triangles``) and the whole mesh is flipped if most of its
normals point away from the camera.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from stereopipe.errors import ConfigError, EmptyResultError
from stereopipe.frame import StereoFrame
from stereopipe.stage import Stage

METHODS = ("poisson", "ball_pivoting")


def _ensure_normals(cloud: o3d.geometry.PointCloud, camera: np.ndarray) -> None:
    if not cloud.has_normals():
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
        cloud.orient_normals_towards_camera_location(camera)


def poisson_mesh(
    cloud: o3d.geometry.PointCloud, depth: int = 9, density_quantile: float = 0.05, crop: bool = True
) -> o3d.geometry.TriangleMesh:
    """Screened Poisson surface of an oriented cloud, trimmed where the surface is poorly supported.

    Args:
        depth: octree depth (resolution 2^depth over the cloud's extent).
        density_quantile: vertices whose Poisson density (number of supporting points) is in the
            lowest ``density_quantile`` fraction are removed, with their triangles.
        crop: also crop to the cloud's axis-aligned bounding box (Poisson closes surfaces beyond
            the data).
    """
    mesh, densities = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(cloud, depth=depth)
    dens = np.asarray(densities)
    if density_quantile > 0 and dens.size:
        mesh.remove_vertices_by_mask(dens < np.quantile(dens, density_quantile))
    if crop and len(mesh.vertices):
        mesh = mesh.crop(cloud.get_axis_aligned_bounding_box())
    return mesh


def ball_pivoting_mesh(
    cloud: o3d.geometry.PointCloud, radii: tuple[float, ...] | None = None
) -> o3d.geometry.TriangleMesh:
    """Ball-pivoting surface; ``radii`` default to 1, 2 and 4 times the mean nearest-neighbour spacing."""
    if radii is None:
        spacing = float(np.mean(cloud.compute_nearest_neighbor_distance()))
        radii = (spacing, 2 * spacing, 4 * spacing)
    return o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(
        cloud, o3d.utility.DoubleVector(list(radii))
    )


def make_consistent(mesh: o3d.geometry.TriangleMesh, camera: np.ndarray | None = None) -> None:
    """Clean up, make the winding consistent and face ``camera`` (default origin); in place."""
    mesh.remove_degenerate_triangles()
    mesh.remove_duplicated_triangles()
    mesh.remove_duplicated_vertices()
    mesh.remove_unreferenced_vertices()
    if len(mesh.triangles) == 0:
        return
    if mesh.is_edge_manifold():
        mesh.orient_triangles()
    mesh.compute_triangle_normals()
    c = np.zeros(3) if camera is None else np.asarray(camera, dtype=np.float64)
    tri = np.asarray(mesh.triangles)
    centres = np.asarray(mesh.vertices)[tri].mean(axis=1)
    facing = np.einsum("ij,ij->i", np.asarray(mesh.triangle_normals), c - centres)
    if np.mean(facing > 0) < 0.5:  # most triangles face away from the camera: flip the winding
        mesh.triangles = o3d.utility.Vector3iVector(tri[:, ::-1].copy())
        mesh.compute_triangle_normals()
    mesh.compute_vertex_normals()


def reconstruct_mesh(
    cloud: o3d.geometry.PointCloud,
    method: str = "poisson",
    poisson_depth: int = 9,
    density_quantile: float = 0.05,
    radii: tuple[float, ...] | None = None,
    camera: np.ndarray | None = None,
) -> o3d.geometry.TriangleMesh:
    """A mesh of ``cloud`` by ``method`` ("poisson" or "ball_pivoting"), with consistent normals."""
    if method not in METHODS:
        raise ConfigError(f"mesh method must be one of {', '.join(METHODS)}, got {method!r}")
    if len(cloud.points) < 4:
        raise EmptyResultError(f"cannot mesh a cloud of {len(cloud.points)} points (at least 4 needed)")
    cam = np.zeros(3) if camera is None else np.asarray(camera, dtype=np.float64)
    _ensure_normals(cloud, cam)
    if method == "poisson":
        mesh = poisson_mesh(cloud, poisson_depth, density_quantile)
    else:
        mesh = ball_pivoting_mesh(cloud, radii)
    make_consistent(mesh, cam)
    if len(mesh.triangles) == 0:
        raise EmptyResultError(f"{method} meshing produced no triangles from {len(cloud.points)} points")
    return mesh


class MeshStage(Stage):
    """Fills ``frame.mesh`` from ``frame.cloud``.

    Args:
        method: "poisson" (default) or "ball_pivoting".
        poisson_depth: Poisson octree depth.
        density_quantile: fraction of lowest-density Poisson vertices removed.
        radii: ball-pivoting radii in metres (default from the point spacing).
    """

    name = "mesh"

    def __init__(
        self,
        method: str = "poisson",
        poisson_depth: int = 9,
        density_quantile: float = 0.05,
        radii: tuple[float, ...] | None = None,
    ) -> None:
        if method not in METHODS:
            raise ConfigError(f"mesh method must be one of {', '.join(METHODS)}, got {method!r}")
        if not 0.0 <= density_quantile < 1.0:
            raise ConfigError(f"density_quantile must be in [0, 1), got {density_quantile}")
        self.method = method
        self.poisson_depth = poisson_depth
        self.density_quantile = density_quantile
        self.radii = radii

    def __repr__(self) -> str:
        return f"MeshStage(method={self.method!r})"

    def run(self, frame: StereoFrame) -> StereoFrame:
        if frame.cloud is None:
            raise ConfigError("the mesh stage needs a point cloud: run the point-cloud stage first")
        mesh = reconstruct_mesh(
            frame.cloud, self.method, self.poisson_depth, self.density_quantile, self.radii
        )
        frame.mesh = mesh
        frame.info["mesh"] = {
            "method": self.method,
            "vertices": len(mesh.vertices),
            "triangles": len(mesh.triangles),
            "watertight": bool(mesh.is_watertight()),
        }
        return frame
