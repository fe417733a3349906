"""Operations on a single view's organised point grid: normals, flying pixels, triangulation.

A depth map and its 3-D points form an ``H x W`` grid whose neighbours in the image are neighbours on
the surface, except across depth discontinuities. Everything here is an O(H·W) numpy array operation
on that grid, with no nearest-neighbour search:

- :func:`depth_jumps` / :func:`flying_pixels`: the relative depth jump ``|z_p - z_q| / min(z_p, z_q)``
  from each pixel to its 8 neighbours; pixels with a jump above a threshold lie on a depth
  discontinuity, where stereo gives "flying" points strung between foreground and background.
- :func:`grid_normals`: unit normals from the cross product of the grid's horizontal and vertical
  differences (one-sided where a neighbour is invalid or across a jump), averaged over a small window
  and oriented toward the camera.
- :func:`grid_triangles`: two triangles per valid 2 x 2 quad (split along the diagonal with the smaller
  depth jump), dropping any triangle with an edge across a discontinuity or longer than a bound.

Conventions: points in the camera frame of the view, OpenCV axes (x right, y down, z forward), the
camera centre at the origin, depth ``z > 0``; NaN marks invalid pixels. Pixel ``(y, x)`` has the flat
index ``y * W + x``.

Example:
    >>> import numpy as np
    >>> z = np.full((4, 5), 2.0); z[:, 3:] = 4.0                    # a step from 2 m to 4 m
    >>> flying_pixels(z, max_jump=0.05).astype(int)[0]
    array([0, 0, 1, 1, 0])
"""

from __future__ import annotations

import cv2
import numpy as np

from stereopipe.errors import InputError


def _check_grid(points: np.ndarray, name: str = "points") -> np.ndarray:
    arr = np.asarray(points)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise InputError(f"{name} must be an H x W x 3 grid of 3-D points, got shape {arr.shape}")
    return arr


def _check_depth(depth: np.ndarray, name: str = "depth") -> np.ndarray:
    arr = np.asarray(depth)
    if arr.ndim != 2:
        raise InputError(f"{name} must be an H x W depth map, got shape {arr.shape}")
    return arr


def _check_mask(mask: np.ndarray | None, shape: tuple[int, int], name: str = "valid") -> np.ndarray | None:
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.shape != shape:
        raise InputError(f"{name} must be an H x W mask of shape {shape}, got {m.shape}")
    return m.astype(bool, copy=False)


def _shifted(a: np.ndarray, dy: int, dx: int, fill: float | bool) -> np.ndarray:
    """``out[y, x] = a[y + dy, x + dx]`` (first two axes), ``fill`` where that falls outside ``a``."""
    h, w = a.shape[:2]
    out = np.empty_like(a)  # filled only where nothing is shifted in: the border rows and columns
    ys, yd = slice(max(dy, 0), h + min(dy, 0)), slice(max(-dy, 0), h + min(-dy, 0))
    xs, xd = slice(max(dx, 0), w + min(dx, 0)), slice(max(-dx, 0), w + min(-dx, 0))
    out[yd, xd] = a[ys, xs]
    if dy:
        out[slice(h - dy, h) if dy > 0 else slice(0, -dy)] = fill
    if dx:
        out[:, slice(w - dx, w) if dx > 0 else slice(0, -dx)] = fill
    return out


def relative_jump(z1: np.ndarray, z2: np.ndarray) -> np.ndarray:
    """``|z1 - z2| / min(z1, z2)`` elementwise (NaN where either is invalid); symmetric, unitless."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.abs(z1 - z2) / np.minimum(z1, z2)


def _pairs(h: int, w: int) -> list[tuple[tuple[slice, slice], tuple[slice, slice]]]:
    """Slices ``(first, second)`` of the 4 neighbour directions (right, down, down-right, down-left):
    ``a[first]`` and ``a[second]`` are the two ends of every 8-neighbourhood edge, each edge once."""
    return [
        ((slice(0, h), slice(0, w - 1)), (slice(0, h), slice(1, w))),
        ((slice(0, h - 1), slice(0, w)), (slice(1, h), slice(0, w))),
        ((slice(0, h - 1), slice(0, w - 1)), (slice(1, h), slice(1, w))),
        ((slice(0, h - 1), slice(1, w)), (slice(1, h), slice(0, w - 1))),
    ]


def depth_jumps(depth: np.ndarray) -> np.ndarray:
    """The largest relative depth jump from each pixel to its valid 8-neighbours.

    Args:
        depth: ``H x W`` depth (any unit, > 0), NaN invalid.

    Returns:
        ``H x W`` float32: ``max_q |z_p - z_q| / min(z_p, z_q)`` over the valid neighbours ``q``; 0 where
        a valid pixel has no valid neighbour, NaN where the pixel itself is invalid.
    """
    z = _check_depth(depth).astype(np.float32, copy=False)
    out = np.zeros(z.shape, np.float32)
    for first, second in _pairs(*z.shape):
        j = relative_jump(z[first], z[second])
        np.fmax(out[first], j, out=out[first])  # fmax ignores the NaN of invalid neighbours
        np.fmax(out[second], j, out=out[second])
    out[~np.isfinite(z)] = np.nan
    return out


def flying_pixels(depth: np.ndarray, max_jump: float = 0.05, hole_border: bool = False) -> np.ndarray:
    """Valid pixels on a depth discontinuity: a relative jump above ``max_jump`` to an 8-neighbour.

    Both sides of a jump are flagged (the flying point in between belongs to neither surface, and
    stereo matchers smear the foreground over a pixel or so of background). On a surface seen at a
    grazing angle neighbouring depths differ too: about ``1 / (f · tan(angle))`` for focal length
    ``f`` px, so ``max_jump`` 0.05 also drops surfaces seen at less than about 1.5° (KITTI,
    ``f`` = 721 px: a flat road beyond about 60 m).

    Args:
        depth: ``H x W`` depth (> 0), NaN invalid.
        max_jump: largest relative depth difference ``|z_p - z_q| / min(z_p, z_q)`` between
            neighbours on one surface (0.05: 5 %).
        hole_border: also flag valid pixels next to an invalid one inside the image (the matcher's
            holes are mostly occlusions and mismatches, and a jump across a hole is not seen).

    Returns:
        ``H x W`` bool, True for the pixels to drop (never True at invalid pixels).
    """
    if not max_jump > 0:
        raise InputError(f"max_jump must be > 0, got {max_jump}")
    z = _check_depth(depth).astype(np.float32, copy=False)
    valid = np.isfinite(z)
    flag = np.zeros(z.shape, bool)
    for first, second in _pairs(*z.shape):
        z1, z2 = z[first], z[second]
        with np.errstate(invalid="ignore"):
            jump = np.abs(z1 - z2) > np.float32(max_jump) * np.minimum(z1, z2)  # False where either is NaN
        if hole_border:
            v1, v2 = valid[first], valid[second]
            flag[first] |= jump | ~v2
            flag[second] |= jump | ~v1
        else:
            flag[first] |= jump
            flag[second] |= jump
    return flag & valid


def _box_sum(a: np.ndarray, radius: int) -> np.ndarray:
    """Sum of an ``H x W`` float32 array over the ``(2r+1) x (2r+1)`` window around each pixel (zero outside)."""
    k = 2 * radius + 1
    return cv2.boxFilter(a, -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)


def _grid_difference(c: list[np.ndarray], ok: np.ndarray, axis: int, max_jump: float | None) -> list[np.ndarray]:
    """Central difference of the point components ``c`` (three ``H x W`` arrays, x y z) along image
    ``axis`` (1: x, 0: y) at the ``ok`` pixels; one-sided where a neighbour is not ``ok`` or across a
    relative depth jump above ``max_jump``; zero where neither neighbour qualifies."""
    dy, dx = (1, 0) if axis == 0 else (0, 1)
    z = c[2]
    sides = []
    for sign in (1, -1):
        nz = _shifted(z, sign * dy, sign * dx, np.nan)
        good = ok & _shifted(ok, sign * dy, sign * dx, False)
        if max_jump is not None:
            with np.errstate(invalid="ignore"):
                good &= relative_jump(z, nz) <= max_jump
        sides.append(good)
    out = []
    for comp in c:  # (neighbour ahead, else self) - (neighbour behind, else self)
        ahead = np.where(sides[0], _shifted(comp, dy, dx, 0.0), comp)
        behind = np.where(sides[1], _shifted(comp, -dy, -dx, 0.0), comp)
        out.append(ahead - behind)
    return out


def grid_normals(
    points: np.ndarray,
    valid: np.ndarray | None = None,
    max_jump: float | None = 0.05,
    window: int = 5,
) -> np.ndarray:
    """Unit surface normals of an organised point grid, oriented toward the camera (the origin).

    Per pixel the normal is ``∂P/∂y × ∂P/∂x`` from central differences of the neighbouring points
    (one-sided next to an invalid neighbour or a relative depth jump above ``max_jump``); the raw
    unit normals of the valid pixels in a ``window x window`` neighbourhood are then summed and
    renormalised (``window=1``: none), which averages out the matcher's depth noise. Each normal is
    finally flipped, if needed, to point toward the camera centre (``n · p < 0``).

    Args:
        points: ``H x W x 3`` points (camera frame, OpenCV axes), NaN invalid.
        valid: optional ``H x W`` bool; False pixels are treated as invalid.
        max_jump: relative depth jump beyond which a neighbour is on another surface (None: any).
        window: odd size in pixels of the averaging window.

    Returns:
        ``H x W x 3`` float32 unit normals, NaN where the pixel is invalid or neither it nor a pixel
        of its window has a valid neighbour along both grid axes.
    """
    p = _check_grid(points)
    h, w = p.shape[:2]
    if not (isinstance(window, int) and window >= 1 and window % 2 == 1):
        raise InputError(f"window must be a positive odd number of pixels, got {window}")
    c = [np.ascontiguousarray(p[..., i], dtype=np.float32) for i in range(3)]
    ok = np.isfinite(c[0]) & np.isfinite(c[1]) & np.isfinite(c[2])
    v = _check_mask(valid, (h, w))
    if v is not None:
        ok &= v
    c = [np.where(ok, comp, np.float32(np.nan)) for comp in c]
    ux, uy, uz = _grid_difference(c, ok, axis=1, max_jump=max_jump)
    vx, vy, vz = _grid_difference(c, ok, axis=0, max_jump=max_jump)
    n = [vy * uz - vz * uy, vz * ux - vx * uz, vx * uy - vy * ux]  # dv x du: toward the camera
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = 1.0 / np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
        has = ok & np.isfinite(inv)
        n = [np.where(has, comp * inv, np.float32(0.0)) for comp in n]
        if window > 1:  # a pixel without its own normal takes its window's, if the window has one
            n = [_box_sum(comp, window // 2) for comp in n]
            inv = 1.0 / np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
            has = ok & np.isfinite(inv)
        else:
            inv = np.ones_like(inv)
        away = (n[0] * c[0] + n[1] * c[1] + n[2] * c[2]) > 0
    sign = np.where(away, -inv, inv)
    sign[~has] = np.nan
    return np.stack([comp * sign for comp in n], axis=2).astype(np.float32, copy=False)


def grid_triangles(
    points: np.ndarray,
    valid: np.ndarray | None = None,
    max_jump: float | None = 0.05,
    max_edge: float | None = None,
) -> np.ndarray:
    """Triangles over an organised point grid, two per 2 x 2 quad of valid pixels, facing the camera.

    A quad of four valid pixels is split along the diagonal with the smaller relative depth jump; a
    quad with exactly three valid pixels gives the one triangle they form. A triangle is dropped when
    one of its three edges joins pixels whose relative depth jump exceeds ``max_jump`` (a depth
    discontinuity) or whose 3-D distance exceeds ``max_edge``. The winding is counter-clockwise seen
    from the camera (normals ``(v1 - v0) × (v2 - v0)`` toward it).

    Args:
        points: ``H x W x 3`` points (camera frame, OpenCV axes), NaN invalid.
        valid: optional ``H x W`` bool; False pixels are left out.
        max_jump: relative depth jump ``|z_i - z_j| / min(z_i, z_j)`` allowed along an edge (None: any).
        max_edge: longest edge in the points' units (None: no bound).

    Returns:
        ``F x 3`` int64 flat pixel indices ``y * W + x`` of the triangles' vertices.
    """
    p = _check_grid(points)
    h, w = p.shape[:2]
    z = np.ascontiguousarray(p[..., 2], dtype=np.float32)
    mask = np.isfinite(z) & np.isfinite(p[..., 0]) & np.isfinite(p[..., 1])
    v = _check_mask(valid, (h, w))
    if v is not None:
        mask &= v
    if h < 2 or w < 2:
        return np.zeros((0, 3), np.int64)
    z = np.where(mask, z, np.float32(np.nan))
    # quad corners a = (y, x), b = (y, x+1), c = (y+1, x), d = (y+1, x+1) for y < H-1, x < W-1
    corner = {"a": (slice(0, -1), slice(0, -1)), "b": (slice(0, -1), slice(1, None)),
              "c": (slice(1, None), slice(0, -1)), "d": (slice(1, None), slice(1, None))}
    offset = {"a": 0, "b": 1, "c": w, "d": w + 1}  # flat index of each corner relative to a
    ok = {k: mask[sl] for k, sl in corner.items()}
    zc = {k: z[sl] for k, sl in corner.items()}
    pc = {k: p[sl] for k, sl in corner.items()}

    def edge_ok(i: str, j: str) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            if max_jump is None:
                good = ok[i] & ok[j]
            else:  # False where either end is invalid (NaN)
                good = np.abs(zc[i] - zc[j]) <= np.float32(max_jump) * np.minimum(zc[i], zc[j])
            if max_edge is not None:
                good &= np.linalg.norm(pc[i] - pc[j], axis=2) <= max_edge
        return good

    full = ok["a"] & ok["b"] & ok["c"] & ok["d"]
    with np.errstate(invalid="ignore"):  # |za - zd| / min(za, zd) < |zb - zc| / min(zb, zc), no division
        split_ad = full & (np.abs(zc["a"] - zc["d"]) * np.minimum(zc["b"], zc["c"])
                           < np.abs(zc["b"] - zc["c"]) * np.minimum(zc["a"], zc["d"]))
    split_bc = full & ~split_ad
    e = {pair: edge_ok(*pair) for pair in ("ab", "ac", "bd", "cd", "ad", "bc")}
    # the four possible triangles: corners, when the quad chooses it, and its edge test
    candidates = (
        (("a", "c", "b"), split_bc | ~ok["d"], e["ac"] & e["bc"] & e["ab"]),
        (("b", "c", "d"), split_bc | ~ok["a"], e["bc"] & e["cd"] & e["bd"]),
        (("a", "c", "d"), split_ad | ~ok["b"], e["ac"] & e["cd"] & e["ad"]),
        (("a", "d", "b"), split_ad | ~ok["c"], e["ad"] & e["bd"] & e["ab"]),
    )
    tris = []
    for names, chosen, edges in candidates:
        quad = np.flatnonzero(chosen & edges)  # the edge test implies valid corners
        a = quad + quad // (w - 1)  # quad index y * (W-1) + x -> pixel index y * W + x
        tris.append(a[:, None] + np.array([offset[n] for n in names], np.int64))
    return np.concatenate(tris, axis=0)
