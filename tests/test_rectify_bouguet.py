"""Bouguet rectification (numpy) against ``cv2.stereoRectify`` on random rigs (horizontal and vertical)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib.rectification import StereoRectification, stereo_rectify, undistort_points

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


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(a).max())


def rectify(r: dict, size: tuple[int, int], **kw) -> StereoRectification:
    """:func:`stereo_rectify` of one rig of :func:`random_rig`."""
    return stereo_rectify(r["K1"], r["D1"], r["K2"], r["D2"], size, r["R"], r["T"], **kw)


@pytest.mark.parametrize("alpha", [-1.0, 0.0, 0.4, 1.0])
@pytest.mark.parametrize("zero_disparity", [True, False])
def test_matches_opencv_on_random_rigs(alpha: float, zero_disparity: bool) -> None:
    # 50 rigs (25 horizontal, 25 vertical, 0/4/5/8/12/14 coefficients).
    worst, roi_exact, roi_total = 0.0, 0, 0
    for seed, size, new_size in ((1, (640, 480), None), (2, (200, 160), (240, 180))):
        for i, r in enumerate(rigs(seed, 25, size)):
            out = rectify(r, size, alpha=alpha, new_image_size=new_size, zero_disparity=zero_disparity)
            ref = cv2.stereoRectify(
                r["K1"], r["D1"], r["K2"], r["D2"], size, r["R"], r["T"].reshape(3, 1),
                flags=cv2.CALIB_ZERO_DISPARITY if zero_disparity else 0, alpha=alpha,
                newImageSize=new_size or (0, 0),
            )  # fmt: skip
            for name, expected in zip(("R1", "R2", "P1", "P2", "Q"), ref[:5], strict=True):
                err = rel_err(expected, getattr(out, name))
                worst = max(worst, err)
                assert err < 1e-6, f"seed {seed} rig {i} {name}: relative error {err:.2e}"
            vertical = abs(ref[3][1, 3]) > abs(ref[3][0, 3])
            assert out.vertical == vertical == (i % 2 == 1)
            for mine, theirs in ((out.roi1, ref[5]), (out.roi2, ref[6])):
                # ROIs are ceil/floor of values that can sit exactly on an integer (alpha = 0 fits the
                # image exactly): allow one pixel there, and require nearly all to be identical.
                diff = np.abs(np.array(mine) - np.array(theirs))
                assert diff.max() <= 1, f"rig {i}: roi {mine} vs OpenCV {theirs}"
                roi_exact += int(diff.max() == 0)
                roi_total += 1
    print(f"alpha={alpha} zero_disparity={zero_disparity}: worst relative error {worst:.1e}, ROIs identical "
          f"{roi_exact}/{roi_total}")  # fmt: skip
    assert roi_exact >= 0.9 * roi_total


def test_padded_distortion_gives_the_same_rectification() -> None:
    # Zero-padding the coefficients to 14 is the same lens model (the tilt terms are zero).
    for r in rigs(8, 6, (320, 240)):
        padded = {**r, "D1": np.pad(r["D1"], (0, 14 - len(r["D1"]))), "D2": np.pad(r["D2"], (0, 14 - len(r["D2"])))}
        a, b = rectify(r, (320, 240), alpha=0.3), rectify(padded, (320, 240), alpha=0.3)
        for name in ("R1", "R2", "P1", "P2", "Q"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-9)


def test_rectified_rig_is_row_aligned() -> None:
    # Geometric check independent of OpenCV: a 3-D point projects to the same row in both rectified views.
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-1, 1, (50, 2)), rng.uniform(2, 8, 50)]
    for i, r in enumerate(rigs(3, 6, (640, 480))):
        out = rectify(r, (640, 480), alpha=0.0)
        Xr = X @ out.R1.T  # world = left camera frame; rectified left frame
        h1 = np.c_[Xr, np.ones(50)] @ out.P1.T
        h2 = np.c_[Xr, np.ones(50)] @ out.P2.T
        p1, p2 = h1[:, :2] / h1[:, 2:], h2[:, :2] / h2[:, 2:]
        across = 1 if i % 2 == 0 else 0  # rows agree for horizontal rigs, columns for vertical ones
        np.testing.assert_allclose(p1[:, across], p2[:, across], atol=1e-8)
        # and the rotations are proper
        for Rm in (out.R1, out.R2):
            np.testing.assert_allclose(Rm @ Rm.T, np.eye(3), atol=1e-12)
            assert np.linalg.det(Rm) == pytest.approx(1.0)


def test_undistort_points_matches_opencv() -> None:
    rng = np.random.default_rng(5)
    for i, r in enumerate(rigs(4, 12, (640, 480))):
        pts = rng.uniform([0, 0], [639, 479], (40, 2))
        R1 = cv2.Rodrigues(rng.normal(size=3) * 0.03)[0]
        P = np.hstack([r["K2"], np.zeros((3, 1))])
        ref = cv2.undistortPoints(pts[:, None], r["K1"], r["D1"], R=R1, P=P)[:, 0]
        np.testing.assert_allclose(undistort_points(pts, r["K1"], r["D1"], R1, P), ref, atol=1e-6, err_msg=f"rig {i}")


def test_inputs_of_any_float_type_give_float64() -> None:
    r = [r for r in rigs(6, 24, (640, 480)) if len(r["D1"]) == 5][0]
    as32 = {k: (v.astype(np.float32) if isinstance(v, np.ndarray) else v) for k, v in r.items()}
    out64, out32 = rectify(r, (640, 480), alpha=0.5), rectify(as32, (640, 480), alpha=0.5)
    assert out32.P1.dtype == np.float64
    for name in ("R1", "R2", "P1", "P2"):
        np.testing.assert_allclose(getattr(out32, name), getattr(out64, name), rtol=1e-4, atol=1e-4)
    as_lists = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r.items()}
    np.testing.assert_array_equal(rectify(as_lists, (640, 480), alpha=0.5).P2, out64.P2)


def test_bad_alpha_and_distortion_raise() -> None:
    r = rigs(7, 1, (64, 48))[0]
    with pytest.raises(ValueError, match="alpha"):
        rectify(r, (64, 48), alpha=1.5)
    with pytest.raises(ValueError, match="distortion coefficients"):
        rectify({**r, "D1": np.zeros(6)}, (64, 48))
