"""Point clouds and triangle meshes as plain numpy data (what ``frame.cloud`` and ``frame.mesh`` hold).

The stages and the exporters work on these records without Open3D; :meth:`PointCloud.to_open3d` and
:meth:`TriangleMesh.to_open3d` (which import Open3D on first use) hand them to Open3D, and
:meth:`PointCloud.from_open3d` / :meth:`TriangleMesh.from_open3d` take Open3D geometry back (any
object with Open3D's ``points`` / ``colors`` / ``normals`` or ``vertices`` / ``triangles`` /
``vertex_colors`` / ``vertex_normals`` vectors).

Conventions: points in metres in the rectified first camera's frame (OpenCV axes: x right, y down,
z forward); colours RGB uint8; normals unit float32 vectors (toward the camera for a single view).

Example:
    >>> import numpy as np
    >>> cloud = PointCloud(np.zeros((2, 3), np.float32), colors=np.full((2, 3), 255, np.uint8))
    >>> len(cloud), cloud.has_colors(), cloud.has_normals()
    (2, True, False)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from stereopipe.errors import InputError


def _rows(a: Any, n: int | None, name: str, dtype: type, cols: int = 3) -> np.ndarray:
    arr = np.ascontiguousarray(a, dtype=dtype)
    if arr.ndim != 2 or arr.shape[1] != cols or (n is not None and len(arr) != n):
        want = f"{n if n is not None else 'N'} x {cols}"
        raise InputError(f"{name} must be {want}, got shape {arr.shape}")
    return arr


def colors_to_uint8(colors: Any) -> np.ndarray:
    """RGB colours as uint8: uint8 input unchanged, floats in [0, 1] scaled by 255, rounded and clipped."""
    col = np.asarray(colors)
    if col.dtype == np.uint8:
        return col
    return np.clip(np.rint(col.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)


def finite_points(points: np.ndarray) -> np.ndarray:
    """``(...)`` bool of a ``(..., 3)`` point array: True where x, y and z are all finite.

    (Three elementwise tests: ``np.isfinite(p).all(axis=-1)`` reduces over a length-3 axis, which is
    an order of magnitude slower.)
    """
    p = np.asarray(points)
    return np.isfinite(p[..., 0]) & np.isfinite(p[..., 1]) & np.isfinite(p[..., 2])


def unit_rows(v: np.ndarray) -> np.ndarray:
    """``v`` (N x 3) with each row divided by its length; zero rows stay zero. float32."""
    v = np.asarray(v, dtype=np.float32)
    n = np.linalg.norm(v, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, v / n, np.float32(0.0)).astype(np.float32, copy=False)


@dataclass
class PointCloud:
    """A coloured point cloud.

    Attributes:
        points: N x 3 float32 positions in metres.
        colors: N x 3 uint8 RGB, or None.
        normals: N x 3 float32 unit normals, or None.
    """

    points: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.points = _rows(self.points, None, "cloud points", np.float32)
        n = len(self.points)
        if self.colors is not None:
            self.colors = _rows(colors_to_uint8(self.colors), n, "cloud colors", np.uint8)
        if self.normals is not None:
            self.normals = _rows(self.normals, n, "cloud normals", np.float32)

    def __len__(self) -> int:
        return len(self.points)

    def has_colors(self) -> bool:
        return self.colors is not None

    def has_normals(self) -> bool:
        return self.normals is not None

    def select(self, index: np.ndarray) -> PointCloud:
        """The points at ``index`` (an int array or an N bool mask), with their colours and normals."""
        return PointCloud(
            self.points[index],
            None if self.colors is None else self.colors[index],
            None if self.normals is None else self.normals[index],
        )

    def to_open3d(self) -> Any:
        """An ``open3d.geometry.PointCloud`` (float64, colours in [0, 1]); imports Open3D."""
        import open3d as o3d

        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points.astype(np.float64)))
        if self.colors is not None:
            cloud.colors = o3d.utility.Vector3dVector(self.colors.astype(np.float64) / 255.0)
        if self.normals is not None:
            cloud.normals = o3d.utility.Vector3dVector(self.normals.astype(np.float64))
        return cloud

    @classmethod
    def from_open3d(cls, cloud: Any) -> PointCloud:
        """From an ``open3d.geometry.PointCloud`` (colours in [0, 1] become uint8)."""
        colors = np.asarray(cloud.colors) if cloud.has_colors() else None
        normals = np.asarray(cloud.normals) if cloud.has_normals() else None
        return cls(np.asarray(cloud.points), colors, normals)


def as_point_cloud(cloud: Any) -> PointCloud:
    """``cloud`` itself if it is a :class:`PointCloud`, else converted from Open3D's."""
    return cloud if isinstance(cloud, PointCloud) else PointCloud.from_open3d(cloud)


@dataclass
class TriangleMesh:
    """A triangle mesh with per-vertex colours and normals.

    Attributes:
        vertices: N x 3 float32 positions in metres.
        triangles: M x 3 int32 vertex indices, counter-clockwise seen from the side the normals face.
        colors: N x 3 uint8 RGB per vertex, or None.
        normals: N x 3 float32 unit vertex normals, or None.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.vertices = _rows(self.vertices, None, "mesh vertices", np.float32)
        n = len(self.vertices)
        self.triangles = _rows(self.triangles, None, "mesh triangles", np.int32)
        if len(self.triangles) and (self.triangles.min() < 0 or self.triangles.max() >= n):
            raise InputError(f"mesh triangles index vertices outside 0..{n - 1}")
        if self.colors is not None:
            self.colors = _rows(colors_to_uint8(self.colors), n, "mesh colors", np.uint8)
        if self.normals is not None:
            self.normals = _rows(self.normals, n, "mesh normals", np.float32)

    @property
    def triangle_normals(self) -> np.ndarray:
        """M x 3 float32 unit normals ``(v1 - v0) x (v2 - v0)`` of the triangles."""
        v = self.vertices[self.triangles].astype(np.float64)
        return unit_rows(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]))

    def compute_vertex_normals(self) -> None:
        """Set :attr:`normals` to the area-weighted mean of the adjacent triangles' normals."""
        v = self.vertices[self.triangles].astype(np.float64)
        area_normals = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])  # length = 2 x area
        n = len(self.vertices)
        flat = self.triangles.ravel()
        summed = np.stack(
            [np.bincount(flat, np.repeat(area_normals[:, k], 3), minlength=n) for k in range(3)], axis=1
        )
        self.normals = unit_rows(summed)

    def has_colors(self) -> bool:
        return self.colors is not None

    def has_normals(self) -> bool:
        return self.normals is not None

    def to_open3d(self) -> Any:
        """An ``open3d.geometry.TriangleMesh`` (float64, colours in [0, 1]); imports Open3D."""
        import open3d as o3d

        mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(self.vertices.astype(np.float64)),
            o3d.utility.Vector3iVector(self.triangles),
        )
        if self.colors is not None:
            mesh.vertex_colors = o3d.utility.Vector3dVector(self.colors.astype(np.float64) / 255.0)
        if self.normals is not None:
            mesh.vertex_normals = o3d.utility.Vector3dVector(self.normals.astype(np.float64))
        return mesh

    @classmethod
    def from_open3d(cls, mesh: Any) -> TriangleMesh:
        """From an ``open3d.geometry.TriangleMesh`` (colours in [0, 1] become uint8)."""
        colors = np.asarray(mesh.vertex_colors) if mesh.has_vertex_colors() else None
        normals = np.asarray(mesh.vertex_normals) if mesh.has_vertex_normals() else None
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.triangles), colors, normals)


def as_triangle_mesh(mesh: Any) -> TriangleMesh:
    """``mesh`` itself if it is a :class:`TriangleMesh`, else converted from Open3D's."""
    return mesh if isinstance(mesh, TriangleMesh) else TriangleMesh.from_open3d(mesh)
