"""Organised-grid operations on depth maps with known geometry: planes, a sphere, a depth step."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from stereopipe.errors import InputError
from stereopipe.grid import depth_jumps, flying_pixels, grid_normals, grid_triangles

H, W, F = 48, 64, 80.0  # image size and focal length (px); principal point at the centre


def _rays() -> np.ndarray:
    """H x W x 3 viewing rays with z = 1 (OpenCV camera frame)."""
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    return np.stack([(xs - (W - 1) / 2) / F, (ys - (H - 1) / 2) / F, np.ones_like(xs)], axis=-1)


def _plane(normal: tuple[float, float, float], distance: float) -> tuple[np.ndarray, np.ndarray]:
    """Points of the plane ``n · X = -distance`` (n toward the camera) seen by every pixel, and unit n."""
    n = np.asarray(normal, np.float64)
    n /= np.linalg.norm(n)
    rays = _rays()
    return (rays * (-distance / (rays @ n))[..., None]).astype(np.float32), n


def _sphere(centre: np.ndarray, radius: float) -> np.ndarray:
    """Points of the near side of a sphere where the rays hit it, NaN elsewhere."""
    d = _rays() / np.linalg.norm(_rays(), axis=-1, keepdims=True)
    b = d @ centre
    disc = b**2 - (centre @ centre - radius**2)
    with np.errstate(invalid="ignore"):
        t = b - np.sqrt(disc)  # the first intersection
    return (d * t[..., None]).astype(np.float32)


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("...k,...k->...", a, b), -1.0, 1.0)))


@pytest.mark.parametrize("window", [1, 5])
def test_normals_of_a_tilted_plane_are_the_plane_normal_toward_the_camera(window: int) -> None:
    pts, n = _plane((0.3, -0.4, -1.0), 3.0)
    normals = grid_normals(pts, window=window)
    assert normals.shape == (H, W, 3) and normals.dtype == np.float32
    assert np.isfinite(normals).all()
    assert _angles_deg(normals, n).max() < 0.05  # float32 points
    assert (np.einsum("ijk,ijk->ij", normals, pts) < 0).all()  # n · p < 0: toward the camera at the origin


def test_normals_of_a_sphere_match_the_analytic_normals() -> None:
    centre, radius = np.array([0.1, -0.05, 2.0]), 0.5
    pts = _sphere(centre, radius)
    inside = np.isfinite(pts).all(axis=2)
    assert 0.3 < inside.mean() < 0.9
    truth = (pts - centre) / radius  # outward normals, which face the camera on the near side
    raw = grid_normals(pts, window=1)
    smooth = grid_normals(pts, window=5)
    # well inside the silhouette (at the rim the sphere is seen edge-on and the grid is very uneven)
    grazing = np.einsum("ijk,ijk->ij", truth, -pts / np.linalg.norm(pts, axis=2, keepdims=True))
    core = inside & (grazing > 0.5)
    assert _angles_deg(raw[core], truth[core]).max() < 1.0
    assert np.median(_angles_deg(smooth[core], truth[core])) < 1.0
    assert np.isnan(raw[~inside]).all() and np.isnan(smooth[~inside]).all()


def test_normals_do_not_mix_the_two_sides_of_a_depth_step() -> None:
    """One-sided differences at a jump: next to the step each side keeps its own plane's normal."""
    near, n_near = _plane((0.0, 0.0, -1.0), 2.0)
    far, n_far = _plane((0.5, 0.0, -1.0), 4.0)
    pts = far.copy()
    pts[:, : W // 2] = near[:, : W // 2]
    normals = grid_normals(pts, window=1, max_jump=0.05)
    assert _angles_deg(normals[:, W // 2 - 1], n_near).max() < 0.05
    assert _angles_deg(normals[:, W // 2], n_far).max() < 0.05
    mixed = grid_normals(pts, window=1, max_jump=None)  # without the test the step tilts them
    assert _angles_deg(mixed[:, W // 2 - 1], n_near).min() > 10


def test_flying_pixels_are_the_pixels_at_a_depth_step() -> None:
    depth = np.full((H, W), 2.0, np.float32)
    depth[:, W // 2 :] = 3.0
    depth[10, W // 2 - 1] = 2.5  # a flying pixel between the surfaces
    flag = flying_pixels(depth, max_jump=0.05)
    edge = np.zeros((H, W), bool)
    edge[:, W // 2 - 1 : W // 2 + 1] = True
    edge[9:12, W // 2 - 2] = True  # the flying pixel's jump also flags its near-side neighbours
    np.testing.assert_array_equal(flag, edge)
    assert not flying_pixels(depth, max_jump=0.6).any()  # 3 / 2 - 1 = 0.5 is below 0.6


def test_flying_pixels_keep_a_slanted_surface_and_see_holes_only_when_asked() -> None:
    pts, _ = _plane((0.6, 0.3, -1.0), 3.0)  # steep but smooth: neighbour jumps well below 5 %
    depth = pts[..., 2].copy()
    assert np.nanmax(depth_jumps(depth)) < 0.05
    assert not flying_pixels(depth).any()
    depth[20:23, 30:33] = np.nan  # a hole
    assert not flying_pixels(depth).any()
    border = flying_pixels(depth, hole_border=True)
    assert border.sum() == 5 * 5 - 3 * 3 and border[19:24, 29:34].sum() == 16
    assert not border[np.isnan(depth)].any()


def _edges(tri: np.ndarray) -> Counter:
    pairs = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    return Counter(map(tuple, pairs.tolist()))


def _facing_camera(pts: np.ndarray, tri: np.ndarray) -> np.ndarray:
    v = pts.reshape(-1, 3).astype(np.float64)[tri]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    return np.einsum("ij,ij->i", n, -v.mean(axis=1)) > 0


def test_grid_mesh_of_a_plane_is_closed_over_the_valid_area() -> None:
    pts, _ = _plane((0.2, -0.1, -1.0), 3.0)
    pts[30:35, 10:20] = np.nan  # a hole inside the plane
    tri = grid_triangles(pts)
    valid = np.isfinite(pts).all(axis=2)
    # two triangles per 2 x 2 block of valid pixels, one per block with three (the hole's corners)
    corners = valid[:-1, :-1].astype(int) + valid[1:, :-1] + valid[:-1, 1:] + valid[1:, 1:]
    assert np.sum(corners == 3) == 4
    assert len(tri) == 2 * np.sum(corners == 4) + np.sum(corners == 3)
    assert set(np.unique(tri)) == set(np.flatnonzero(valid))
    edges = _edges(tri)
    assert max(edges.values()) == 2  # edge-manifold
    boundary = sum(1 for c in edges.values() if c == 1)
    # the outer rim, and the hole's 6 x 11-step rim with its 4 corners cut by one diagonal each
    assert boundary == 2 * (H - 1) + 2 * (W - 1) + 2 * (6 + 11) - 4
    n_vertices, n_edges = len(np.unique(tri)), len(edges)
    assert n_vertices - n_edges + len(tri) == 0  # Euler characteristic of a disc with one hole
    assert _facing_camera(pts, tri).all()


def test_grid_mesh_has_no_triangle_across_a_depth_discontinuity() -> None:
    near, _ = _plane((0.0, 0.0, -1.0), 2.0)
    far, _ = _plane((0.0, 0.3, -1.0), 3.0)
    pts = far.copy()
    pts[:, : W // 2] = near[:, : W // 2]
    tri = grid_triangles(pts, max_jump=0.05)
    z = pts.reshape(-1, 3)[tri][..., 2]
    assert (z.max(axis=1) / z.min(axis=1) - 1 < 0.05).all()
    assert len(tri) == 2 * (H - 1) * (W - 2)  # every quad but the column across the step
    assert _facing_camera(pts, tri).all()
    assert len(grid_triangles(pts, max_jump=None)) == 2 * (H - 1) * (W - 1)


def test_grid_mesh_edge_length_bound_and_three_valid_corners() -> None:
    pts, _ = _plane((0.0, 0.0, -1.0), 2.0)  # pixel spacing 2 / 80 = 0.025 m, diagonals 0.035 m
    assert len(grid_triangles(pts, max_edge=0.03)) == 0
    assert len(grid_triangles(pts, max_edge=0.04)) == 2 * (H - 1) * (W - 1)
    small = pts[:2, :2].copy()
    small[1, 1] = np.nan
    tri = grid_triangles(small)
    assert tri.tolist() == [[0, 2, 1]] and _facing_camera(small, tri).all()


def test_grid_functions_check_their_inputs() -> None:
    with pytest.raises(InputError, match="H x W x 3"):
        grid_normals(np.zeros((4, 4)))
    with pytest.raises(InputError, match="H x W depth"):
        flying_pixels(np.zeros((4, 4, 3)))
    with pytest.raises(InputError, match="valid"):
        grid_triangles(np.zeros((4, 4, 3)), valid=np.ones((3, 4), bool))
    with pytest.raises(InputError, match="window"):
        grid_normals(np.zeros((4, 4, 3)), window=4)
