"""Bouguet rectification in torch against ``cv2.stereoRectify`` on random rigs (horizontal and vertical)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from stereopipe.rectify.bouguet import stereo_rectify
from stereopipe.rectify.undistort import undistort_rectify_points

N_COEFFS = (0, 4, 5, 8, 12, 14)


def random_rig(rng: np.random.Generator, size: tuple[int, int], vertical: bool, n_coeffs: int) -> dict:
    """A random calibrated rig: K, distortion up to |k1| = 0.3, rotation up to 5 degrees, baseline 5-50 cm."""
    w, h = size

    def camera() -> np.ndarray:
        f = rng.uniform(0.6, 1.6) * w
        return np.array(
            [
                [f * rng.uniform(0.97, 1.03), 0, w / 2 + rng.uniform(-0.08, 0.08) * w],
                [0, f, h / 2 + rng.uniform(-0.08, 0.08) * h],
                [0, 0, 1],
            ]
        )

    def distortion() -> np.ndarray:
        d = np.zeros(n_coeffs)
        if n_coeffs:
            d[0] = rng.uniform(-0.3, 0.3)
            d[1] = rng.uniform(-0.1, 0.1)
            d[2:4] = rng.uniform(-2e-3, 2e-3, 2)
        if n_coeffs >= 5:
            d[4] = rng.uniform(-0.05, 0.05)
        if n_coeffs >= 8:
            d[5:8] = rng.uniform(-0.02, 0.02, 3)
        if n_coeffs >= 12:
            d[8:12] = rng.uniform(-2e-3, 2e-3, 4)
        if n_coeffs == 14:
            d[12:14] = rng.uniform(-0.01, 0.01, 2)  # sensor tilt, radians
        return d

    axis = rng.normal(size=3)
    angle = np.deg2rad(rng.uniform(-5, 5))
    R = cv2.Rodrigues(axis / np.linalg.norm(axis) * angle)[0]
    b = rng.uniform(0.05, 0.5)
    T = np.array([-b * rng.choice([1, -1]), b * rng.uniform(-0.1, 0.1), b * rng.uniform(-0.1, 0.1)])
    if vertical:
        T = T[[1, 0, 2]]
    K1, D1, K2, D2 = camera(), distortion(), camera(), distortion()
    return {"K1": K1, "D1": D1, "K2": K2, "D2": D2, "R": R, "T": T, "size": size}


def rigs(seed: int, count: int, size: tuple[int, int]) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [
        random_rig(rng, size, vertical=i % 2 == 1, n_coeffs=N_COEFFS[i % len(N_COEFFS)]) for i in range(count)
    ]


def batch(rig_list: list[dict], key: str) -> torch.Tensor:
    return torch.from_numpy(np.stack([r[key] for r in rig_list]))


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(a).max())


def rectify_grouped(rig_list: list[dict], size, **kw) -> list:
    """Batched :func:`stereo_rectify` over rigs grouped by distortion length; per-rig (out, index) pairs."""
    result: list = [None] * len(rig_list)
    for n in N_COEFFS:
        idx = [i for i, r in enumerate(rig_list) if len(r["D1"]) == n]
        if not idx:
            continue
        group = [rig_list[i] for i in idx]
        out = stereo_rectify(
            batch(group, "K1"), batch(group, "D1"), batch(group, "K2"), batch(group, "D2"), size,
            batch(group, "R"), batch(group, "T"), **kw,
        )  # fmt: skip
        for j, i in enumerate(idx):
            result[i] = (out, j)
    return result


@pytest.mark.parametrize("alpha", [-1.0, 0.0, 0.4, 1.0])
@pytest.mark.parametrize("zero_disparity", [True, False])
def test_matches_opencv_on_random_rigs(alpha: float, zero_disparity: bool) -> None:
    # 50 rigs (25 horizontal, 25 vertical, 0/4/5/8/12/14 coefficients), batched per distortion length.
    worst, roi_exact, roi_total = 0.0, 0, 0
    for seed, size, new_size in ((1, (640, 480), None), (2, (200, 160), (240, 180))):
        rig_list = rigs(seed, 25, size)
        kw = {"alpha": alpha, "new_image_size": new_size, "zero_disparity": zero_disparity}
        outs = rectify_grouped(rig_list, size, **kw)
        for i, (r, (out, j)) in enumerate(zip(rig_list, outs, strict=True)):
            ref = cv2.stereoRectify(
                r["K1"], r["D1"], r["K2"], r["D2"], size, r["R"], r["T"].reshape(3, 1),
                flags=cv2.CALIB_ZERO_DISPARITY if zero_disparity else 0, alpha=alpha,
                newImageSize=new_size or (0, 0),
            )  # fmt: skip
            for name, expected in zip(("R1", "R2", "P1", "P2", "Q"), ref[:5], strict=True):
                err = rel_err(expected, getattr(out, name)[j].numpy())
                worst = max(worst, err)
                assert err < 1e-6, f"seed {seed} rig {i} {name}: relative error {err:.2e}"
            vertical = abs(ref[3][1, 3]) > abs(ref[3][0, 3])
            assert bool(out.vertical[j]) == vertical == (i % 2 == 1)
            for mine, theirs in ((out.roi1[j], ref[5]), (out.roi2[j], ref[6])):
                # ROIs are ceil/floor of values that can sit exactly on an integer (alpha = 0 fits the
                # image exactly): allow one pixel there, and require nearly all to be identical.
                diff = np.abs(mine.numpy() - np.array(theirs))
                assert diff.max() <= 1, f"rig {i}: roi {mine.tolist()} vs OpenCV {theirs}"
                roi_exact += int(diff.max() == 0)
                roi_total += 1
    print(f"alpha={alpha} zero_disparity={zero_disparity}: worst relative error {worst:.1e}, ROIs identical "
          f"{roi_exact}/{roi_total}")  # fmt: skip
    assert roi_exact >= 0.9 * roi_total


def test_batch_equals_single() -> None:
    # One call over a mixed batch (distortion zero-padded to 14: the same model) equals per-rig calls.
    rig_list = rigs(8, 6, (320, 240))
    n = 14
    D1 = torch.from_numpy(np.stack([np.pad(r["D1"], (0, n - len(r["D1"]))) for r in rig_list]))
    D2 = torch.from_numpy(np.stack([np.pad(r["D2"], (0, n - len(r["D2"]))) for r in rig_list]))
    out = stereo_rectify(
        batch(rig_list, "K1"), D1, batch(rig_list, "K2"), D2, (320, 240), batch(rig_list, "R"),
        batch(rig_list, "T"), alpha=0.3,
    )  # fmt: skip
    for i, (single, j) in enumerate(rectify_grouped(rig_list, (320, 240), alpha=0.3)):
        for name in ("R1", "R2", "P1", "P2", "Q"):
            np.testing.assert_allclose(
                getattr(out, name)[i].numpy(), getattr(single, name)[j].numpy(), rtol=1e-12, atol=1e-9
            )


def test_rectified_rig_is_row_aligned() -> None:
    # Geometric check independent of OpenCV: a 3-D point projects to the same row in both rectified views.
    rig_list = rigs(3, 6, (640, 480))
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-1, 1, (50, 2)), rng.uniform(2, 8, 50)]
    for i, (out, j) in enumerate(rectify_grouped(rig_list, (640, 480), alpha=0.0)):
        R1, P1, P2 = (getattr(out, n)[j].numpy() for n in ("R1", "P1", "P2"))
        Xr = X @ R1.T  # world = left camera frame; rectified left frame
        h1 = np.c_[Xr, np.ones(50)] @ P1.T
        h2 = np.c_[Xr, np.ones(50)] @ P2.T
        p1, p2 = h1[:, :2] / h1[:, 2:], h2[:, :2] / h2[:, 2:]
        across = 1 if i % 2 == 0 else 0  # rows agree for horizontal rigs, columns for vertical ones
        np.testing.assert_allclose(p1[:, across], p2[:, across], atol=1e-8)
        # and the rotations are proper
        for Rm in (out.R1[j].numpy(), out.R2[j].numpy()):
            np.testing.assert_allclose(Rm @ Rm.T, np.eye(3), atol=1e-12)
            assert np.linalg.det(Rm) == pytest.approx(1.0)


def test_undistort_points_matches_opencv() -> None:
    rng = np.random.default_rng(5)
    for i, r in enumerate(rigs(4, 12, (640, 480))):
        pts = rng.uniform([0, 0], [639, 479], (40, 2))
        R1 = cv2.Rodrigues(rng.normal(size=3) * 0.03)[0]
        P = np.hstack([r["K2"], np.zeros((3, 1))])
        ref = cv2.undistortPoints(pts[:, None], r["K1"], r["D1"], R=R1, P=P)[:, 0]
        t = [torch.from_numpy(np.asarray(a))[None] for a in (pts, r["K1"], r["D1"], R1, P)]
        mine = undistort_rectify_points(*t)[0].numpy()
        np.testing.assert_allclose(mine, ref, atol=1e-6, err_msg=f"rig {i}")


def test_float32_and_dtype_device() -> None:
    rig_list = [r for r in rigs(6, 24, (640, 480)) if len(r["D1"]) == 5]
    args64 = [batch(rig_list, "K1"), batch(rig_list, "D1"), batch(rig_list, "K2"), batch(rig_list, "D2")]
    out64 = stereo_rectify(*args64, (640, 480), batch(rig_list, "R"), batch(rig_list, "T"), alpha=0.5)
    assert out64.P1.dtype == torch.float64 and out64.P1.device == args64[0].device
    args32 = [a.float() for a in args64]
    out32 = stereo_rectify(
        *args32, (640, 480), batch(rig_list, "R").float(), batch(rig_list, "T").float(), alpha=0.5
    )
    assert out32.P1.dtype == torch.float32
    for name in ("R1", "R2", "P1", "P2"):
        a32, a64 = getattr(out32, name).double().numpy(), getattr(out64, name).numpy()
        np.testing.assert_allclose(a32, a64, rtol=1e-4, atol=1e-4)


def test_bad_alpha_raises() -> None:
    r = rigs(7, 1, (64, 48))[0]
    t = [torch.from_numpy(np.asarray(r[k]))[None] for k in ("K1", "D1", "K2", "D2")]
    with pytest.raises(ValueError, match="alpha"):
        R, T = torch.from_numpy(r["R"])[None], torch.from_numpy(r["T"])[None]
        stereo_rectify(*t, (64, 48), R, T, alpha=1.5)
