"""Surface meshes (:class:`stereopipe.cloud.TriangleMesh`, numpy): a single view's pixel grid
triangulated, or Open3D's Poisson / ball pivoting.

``grid`` (the default) triangulates the view's organised ``H x W`` point grid over the pixels whose
points the cloud holds: two triangles per 2 x 2 quad, none across a depth discontinuity
(:func:`stereopipe.grid.grid_triangles`), vertex colours and normals from the cloud. It is an O(H·W)
array operation and adds no surface where the camera saw none. A cloud that is not the frame's own
grid points (voxel down-sampled, fused from several views, or a frame without ``points``) is meshed
with Poisson instead, with a warning.

Poisson and ball pivoting need normals; clouds from :class:`stereopipe.pointcloud.PointCloudStage`
carry normals oriented toward the camera, so the mesh faces the camera too. After reconstruction the
triangle winding is made consistent (``orient_triangles``) and the whole mesh is flipped if most of
its normals point away from the camera. Open3D is imported only by those two methods.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from stereopipe.cloud import PointCloud, TriangleMesh, as_point_cloud
from stereopipe.errors import ConfigError, EmptyResultError, InputError
from stereopipe.frame import StereoFrame
from stereopipe.grid import grid_triangles
from stereopipe.stage import Stage

METHODS = ("grid", "poisson", "ball_pivoting")
#: ``reconstruct_mesh`` methods (the grid needs the pixel grid, not only a cloud)
CLOUD_METHODS = ("poisson", "ball_pivoting")
_FIT_SAMPLES = 10_000  # grid points used to fit the pinhole projection in cloud_on_grid


def grid_mesh(
    points: np.ndarray,
    valid: np.ndarray | None = None,
    colors: np.ndarray | None = None,
    normals: np.ndarray | None = None,
    max_jump: float | None = 0.05,
    max_edge: float | None = None,
) -> TriangleMesh:
    """A triangle mesh of an organised point grid (:func:`stereopipe.grid.grid_triangles`), facing the camera.

    Args:
        points: ``H x W x 3`` points in metres (camera frame, OpenCV axes), NaN invalid.
        valid: optional ``H x W`` bool of the pixels to mesh.
        colors: optional ``H x W x 3`` RGB, uint8 or float in [0, 1], for the vertices.
        normals: optional ``H x W x 3`` unit vertex normals (default: from the triangles).
        max_jump: relative depth jump allowed along a triangle edge (None: any).
        max_edge: longest triangle edge in metres (None: no bound).

    Returns:
        The mesh; its vertices are the pixels used by at least one triangle, in row-major order.
    """
    pts = np.asarray(points)
    tri = grid_triangles(pts, valid, max_jump, max_edge)
    h, w = pts.shape[:2]
    used = np.zeros(h * w, bool)
    used[tri.ravel()] = True
    remap = np.cumsum(used) - 1  # flat pixel index -> vertex index (for used pixels)
    vcol = vnrm = None
    if colors is not None:
        col = np.asarray(colors)
        if col.shape != (h, w, 3):
            raise InputError(f"colors must be an H x W x 3 image of shape {(h, w, 3)}, got {col.shape}")
        vcol = col.reshape(-1, 3)[used]
    if normals is not None:
        nrm = np.asarray(normals)
        if nrm.shape != (h, w, 3):
            raise InputError(f"normals must be an H x W x 3 grid of shape {(h, w, 3)}, got {nrm.shape}")
        vnrm = nrm.reshape(-1, 3)[used]
    mesh = TriangleMesh(pts.reshape(-1, 3)[used], remap[tri], vcol, vnrm)
    if vnrm is None:
        mesh.compute_vertex_normals()
    return mesh


def cloud_on_grid(points: np.ndarray, cloud: PointCloud | Any) -> tuple[np.ndarray, np.ndarray]:
    """Where the points of ``cloud`` lie on the pixel grid ``points`` they were taken from.

    The grid is a pinhole view, so ``x = fx · X/Z + cx`` and ``y = fy · Y/Z + cy``; the four numbers are
    fitted to the grid's own points, each cloud point is projected, and it counts as found when the
    grid point at that pixel is the same point (a cloud point that was moved, averaged or added is
    not found).

    Args:
        points: ``H x W x 3`` point grid, NaN invalid.
        cloud: a cloud built from (a subset of) those points (a :class:`~stereopipe.cloud.PointCloud`,
            or Open3D's).

    Returns:
        ``(pixels, rows)``: int64 flat pixel indices ``y * W + x`` and the matching row of each in the
        cloud, both of length M (the points found, each pixel once).
    """
    grid = np.asarray(points)
    h, w = grid.shape[:2]
    none = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    cpts = np.asarray(cloud.points, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        fin = (grid[..., 2] > 0) & np.isfinite(grid[..., 0]) & np.isfinite(grid[..., 1])  # False for NaN z
    flat = np.flatnonzero(fin)
    if not len(cpts) or len(flat) < 2:
        return none
    sample = flat[:: max(1, len(flat) // _FIT_SAMPLES)]  # the pinhole model is exact: a sample fits it
    ys, xs = np.divmod(sample, w)
    g = grid.reshape(-1, 3)[sample].astype(np.float64)
    fit = []
    for coord, axis in ((xs, 0), (ys, 1)):
        ratio = g[:, axis] / g[:, 2]
        var = ratio.var()
        if not var > 0:
            if np.any(coord != coord[0]):
                return none
            fit.append((1.0, float(coord[0])))  # one column (row): any focal length fits
            continue
        f = float(np.mean((ratio - ratio.mean()) * (coord - coord.mean())) / var)
        fit.append((f, float(coord.mean() - f * ratio.mean())))
    (fx, cx), (fy, cy) = fit
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.rint(fx * cpts[:, 0] / cpts[:, 2] + cx)
        v = np.rint(fy * cpts[:, 1] / cpts[:, 2] + cy)
    rows = np.flatnonzero((u >= 0) & (u < w) & (v >= 0) & (v < h))
    pix = v[rows].astype(np.int64) * w + u[rows].astype(np.int64)
    found, c = grid.reshape(-1, 3)[pix], cpts[rows]
    tol = 1e-6 * (np.abs(c[:, 2]) + 1e-3)  # the cloud holds the grid values exactly; this allows rounding
    same = ((np.abs(found[:, 0] - c[:, 0]) <= tol) & (np.abs(found[:, 1] - c[:, 1]) <= tol)
            & (np.abs(found[:, 2] - c[:, 2]) <= tol))
    pix, rows = pix[same], rows[same]
    pix, first = np.unique(pix, return_index=True)
    return pix, rows[first]


def poisson_mesh(cloud: Any, depth: int = 9, density_quantile: float = 0.05, crop: bool = True) -> Any:
    """Screened Poisson surface of an oriented ``open3d.geometry.PointCloud``, trimmed where the
    surface is poorly supported; an ``open3d.geometry.TriangleMesh``.

    Args:
        depth: octree depth (resolution 2^depth over the cloud's extent).
        density_quantile: vertices whose Poisson density (number of supporting points) is in the
            lowest ``density_quantile`` fraction are removed, with their triangles.
        crop: also crop to the cloud's axis-aligned bounding box (Poisson closes surfaces beyond
            the data).
    """
    import open3d as o3d

    mesh, densities = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(cloud, depth=depth)
    dens = np.asarray(densities)
    if density_quantile > 0 and dens.size:
        mesh.remove_vertices_by_mask(dens < np.quantile(dens, density_quantile))
    if crop and len(mesh.vertices):
        mesh = mesh.crop(cloud.get_axis_aligned_bounding_box())
    return mesh


#: Largest ball-pivoting radius, in mean point spacings (the default radii are 1, 2 and 4 spacings).
MAX_BALL_SPACINGS = 20


def ball_pivoting_mesh(cloud: Any, radii: tuple[float, ...] | None = None) -> Any:
    """Ball-pivoting surface of an oriented ``open3d.geometry.PointCloud``; ``radii`` default to 1, 2
    and 4 times the mean nearest-neighbour spacing."""
    import open3d as o3d

    spacing = float(np.mean(cloud.compute_nearest_neighbor_distance())) if len(cloud.points) > 1 else 0.0
    if radii is None:
        radii = (spacing, 2 * spacing, 4 * spacing)
    elif spacing > 0 and max(radii) > MAX_BALL_SPACINGS * spacing:
        # a ball holds ~pi (r / spacing)^2 points of a surface, and each pivot visits them all: a 1000 m
        # ball over a cloud of millimetre spacing ran for more than ten minutes
        raise ConfigError(
            f"mesh.radii: a ball of {max(radii):.4g} m is {max(radii) / spacing:.3g} times the cloud's mean "
            f"point spacing ({spacing:.3g} m); at most {MAX_BALL_SPACINGS} times (coarsen the cloud with "
            "voxel_size for larger balls)")
    return o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(
        cloud, o3d.utility.DoubleVector(list(radii))
    )


def make_consistent(mesh: Any, camera: np.ndarray | None = None) -> None:
    """Clean up an ``open3d.geometry.TriangleMesh``, make its winding consistent and face ``camera``
    (default origin); in place."""
    import open3d as o3d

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
    cloud: PointCloud | Any,
    method: str = "poisson",
    poisson_depth: int = 9,
    density_quantile: float = 0.05,
    radii: tuple[float, ...] | None = None,
    camera: np.ndarray | None = None,
) -> TriangleMesh:
    """A mesh of ``cloud`` by ``method`` ("poisson" or "ball_pivoting", Open3D), with consistent normals.

    A cloud without normals gets Open3D's k-NN normals (30 neighbours) oriented toward ``camera``.
    (The ``grid`` method needs the pixel grid too: :func:`grid_mesh`, or :class:`MeshStage`.)
    """
    import open3d as o3d

    if method not in CLOUD_METHODS:
        raise ConfigError(f"cloud mesh method must be one of {', '.join(CLOUD_METHODS)}, got {method!r}")
    c = as_point_cloud(cloud)
    if len(c) < 4:
        raise EmptyResultError(f"cannot mesh a cloud of {len(c)} points (at least 4 needed)")
    cam = np.zeros(3) if camera is None else np.asarray(camera, dtype=np.float64)
    o3d_cloud = c.to_open3d()
    if not o3d_cloud.has_normals():
        o3d_cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
        o3d_cloud.orient_normals_towards_camera_location(cam)
    if method == "poisson":
        mesh = poisson_mesh(o3d_cloud, poisson_depth, density_quantile)
    else:
        mesh = ball_pivoting_mesh(o3d_cloud, radii)
    make_consistent(mesh, cam)
    if len(mesh.triangles) == 0:
        raise EmptyResultError(f"{method} meshing produced no triangles from {len(c)} points")
    return TriangleMesh.from_open3d(mesh)


class MeshStage(Stage):
    """Fills ``frame.mesh`` from ``frame.cloud`` (and, for ``grid``, the pixel grid ``frame.points``).

    Args:
        method: "grid" (default), "poisson" or "ball_pivoting".
        poisson_depth: Poisson octree depth.
        density_quantile: fraction of lowest-density Poisson vertices removed.
        radii: ball-pivoting radii in metres (default from the point spacing).
        max_depth_jump: grid: relative depth jump ``|z_i - z_j| / min(z_i, z_j)`` allowed along a
            triangle edge; larger jumps are depth discontinuities and get no triangle.
        max_edge: grid: longest triangle edge in metres (None: no bound).
    """

    name = "mesh"

    def __init__(
        self,
        method: str = "grid",
        poisson_depth: int = 9,
        density_quantile: float = 0.05,
        radii: tuple[float, ...] | None = None,
        max_depth_jump: float = 0.05,
        max_edge: float | None = None,
    ) -> None:
        from stereopipe.config import MeshConfig

        # the configuration's checks (bounds with their reasons) serve a stage built in Python too
        cfg = MeshConfig(method=method, poisson_depth=poisson_depth, density_quantile=density_quantile,
                         radii=radii, max_depth_jump=max_depth_jump, max_edge=max_edge)
        self.method = cfg.method
        self.poisson_depth = cfg.poisson_depth
        self.density_quantile = cfg.density_quantile
        self.radii = cfg.radii
        self.max_depth_jump = cfg.max_depth_jump
        self.max_edge = cfg.max_edge

    def __repr__(self) -> str:
        return f"MeshStage(method={self.method!r})"

    def _grid(self, frame: StereoFrame) -> TriangleMesh | None:
        """The grid mesh of the cloud's pixels, or None when the cloud is not the frame's grid points."""
        cloud = as_point_cloud(frame.cloud)
        pts = None if frame.points is None else np.asarray(frame.points)
        if pts is None or pts.ndim != 3 or pts.shape[2] != 3:
            return None
        pix, rows = cloud_on_grid(pts, cloud)
        if len(pix) < 0.5 * len(cloud):
            return None
        h, w = pts.shape[:2]
        valid = np.zeros(h * w, bool)
        valid[pix] = True
        colors = normals = None
        if cloud.colors is not None:
            colors = np.zeros((h * w, 3), np.uint8)
            colors[pix] = cloud.colors[rows]
            colors = colors.reshape(h, w, 3)
        if cloud.normals is not None:
            normals = np.zeros((h * w, 3), np.float32)
            normals[pix] = cloud.normals[rows]
            normals = normals.reshape(h, w, 3)
        return grid_mesh(pts, valid.reshape(h, w), colors, normals, self.max_depth_jump, self.max_edge)

    def run(self, frame: StereoFrame) -> StereoFrame:
        if frame.cloud is None:
            raise ConfigError("the mesh stage needs a point cloud: run the point-cloud stage first")
        method = self.method
        mesh = self._grid(frame) if method == "grid" else None
        if method == "grid" and mesh is None:
            frame.warn(
                "mesh: the cloud is not the frame's pixel grid (voxel down-sampled, fused or without "
                "frame.points), so it was meshed with Poisson instead of the grid"
            )
            method = "poisson"
        if mesh is None:
            mesh = reconstruct_mesh(
                frame.cloud, method, self.poisson_depth, self.density_quantile, self.radii
            )
        elif len(mesh.triangles) == 0:
            raise EmptyResultError(
                f"grid meshing produced no triangles from {len(as_point_cloud(frame.cloud))} points (no 2 x 2 block "
                f"of neighbouring pixels within max_depth_jump={self.max_depth_jump})"
            )
        frame.mesh = mesh
        frame.info["mesh"] = {
            "method": method,
            "vertices": len(mesh.vertices),
            "triangles": len(mesh.triangles),
            # a grid mesh is one open surface seen from the camera: never closed
            "watertight": False if method == "grid" else bool(mesh.to_open3d().is_watertight()),
        }
        return frame
