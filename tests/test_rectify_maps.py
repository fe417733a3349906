"""Undistort-rectify maps (Kornia ``distort_points``) against ``cv2.initUndistortRectifyMap``; remapping."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from conftest import data_path
from test_rectify_bouguet import N_COEFFS, rigs

from calib.rectification import stereo_rectify
from stereopipe.rectify.maps import map_valid_mask, remap_cv2, remap_torch, to_cv2_maps, undistort_rectify_map

SIZE = (200, 160)


def t(a) -> torch.Tensor:
    return torch.from_numpy(np.asarray(a, dtype=np.float64))[None]


@pytest.mark.parametrize("alpha", [-1.0, 0.0, 1.0])
def test_maps_match_opencv(alpha: float) -> None:
    # 12 rigs: every coefficient count (0/4/5/8/12/14) for a horizontal and a vertical rig.
    worst = 0.0
    for i, r in enumerate(rigs(11, 12, SIZE)):
        R1, R2, P1, P2, *_ = cv2.stereoRectify(
            r["K1"], r["D1"], r["K2"], r["D2"], SIZE, r["R"], r["T"].reshape(3, 1), alpha=alpha
        )
        for K, D, Rr, P in ((r["K1"], r["D1"], R1, P1), (r["K2"], r["D2"], R2, P2)):
            mx, my = cv2.initUndistortRectifyMap(K, D, Rr, P, SIZE, cv2.CV_32FC1)
            ref = np.stack([mx, my], -1)
            mine = undistort_rectify_map(t(K), t(D), t(Rr), t(P), SIZE)[0].numpy()
            assert mine.shape == (SIZE[1], SIZE[0], 2)
            # valid area: rectified pixels whose source position (OpenCV's map) is inside the source image
            valid = map_valid_mask(torch.from_numpy(ref)[None], SIZE)[0].numpy()
            assert valid.mean() > 0.05, f"rig {i}: degenerate test rig"
            err = np.abs(mine - ref)[valid].max()
            worst = max(worst, float(err))
            assert err < 0.05, f"rig {i} ({len(D)} coefficients): max map error {err:.4f} px"
    print(f"alpha={alpha}: worst map error over the valid area {worst:.2e} px")


def test_maps_for_a_new_image_size_match_opencv() -> None:
    new = (260, 150)
    for i, r in enumerate(rigs(14, 6, SIZE)):
        T = r["T"].reshape(3, 1)
        _, R2, _, P2, *_ = cv2.stereoRectify(
            r["K1"], r["D1"], r["K2"], r["D2"], SIZE, r["R"], T, alpha=0.5, newImageSize=new
        )
        mx, my = cv2.initUndistortRectifyMap(r["K2"], r["D2"], R2, P2, new, cv2.CV_32FC1)
        ref = np.stack([mx, my], -1)
        mine = undistort_rectify_map(t(r["K2"]), t(r["D2"]), t(R2), t(P2), new)[0].numpy()
        assert mine.shape == (new[1], new[0], 2)
        valid = map_valid_mask(torch.from_numpy(ref)[None], SIZE)[0].numpy()
        assert np.abs(mine - ref)[valid].max() < 0.05, f"rig {i}"


def invertible_over_image(K: np.ndarray, D: np.ndarray, size: tuple[int, int]) -> bool:
    """True when the radial distortion r -> r * radial(r) is increasing out to the image corners."""
    if len(D) == 0:
        return True
    k = np.pad(D, (0, 14 - len(D)))
    w, h = size
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    r_max = np.max(np.hypot((corners[:, 0] - K[0, 2]) / K[0, 0], (corners[:, 1] - K[1, 2]) / K[1, 1]))
    r = np.linspace(0, 1.5 * r_max, 400)  # undistorted radii reach beyond the distorted ones for barrel
    r2 = r * r
    radial = (1 + k[0] * r2 + k[1] * r2**2 + k[4] * r2**3) / (1 + k[5] * r2 + k[6] * r2**2 + k[7] * r2**3)
    return bool(np.all(np.diff(r * radial) > 0))


def test_roi_is_inside_the_valid_area() -> None:
    # For lens models that are invertible over the image, the valid ROI maps inside the source image.
    checked = 0
    for i, r in enumerate(rigs(12, 20, SIZE)):
        if not all(invertible_over_image(r[k], r[d], SIZE) for k, d in (("K1", "D1"), ("K2", "D2"))):
            continue
        for alpha in (0.0, 1.0):
            out = stereo_rectify(r["K1"], r["D1"], r["K2"], r["D2"], SIZE, r["R"], r["T"], alpha=alpha)
            for K, D, Rr, P, roi in (
                (r["K1"], r["D1"], out.R1, out.P1, out.roi1),
                (r["K2"], r["D2"], out.R2, out.P2, out.roi2),
            ):
                maps = undistort_rectify_map(t(K), t(D), t(Rr), t(P), SIZE)
                x, y, w, h = roi
                assert w > 0 and h > 0, f"rig {i} alpha {alpha}: empty ROI"
                inside = map_valid_mask(maps, SIZE)[0, y : y + h, x : x + w]
                assert inside.float().mean() > 0.99, f"rig {i} alpha {alpha}: ROI {(x, y, w, h)} is not valid"
        checked += 1
    print(f"{checked} invertible rigs checked")
    assert checked >= 6, f"only {checked} invertible rigs"


def test_identity_map_keeps_the_image_on_both_backends() -> None:
    # Kornia needs align_corners=True with pixel maps: an identity map must return the image unchanged.
    img = (np.random.default_rng(1).random((37, 53, 3)) * 255).astype(np.uint8)
    K = np.array([[40.0, 0, 26], [0, 40.0, 18], [0, 0, 1]])
    maps = undistort_rectify_map(t(K), torch.zeros(1, 0, dtype=torch.float64), t(np.eye(3)), t(K), (53, 37))
    ys, xs = np.mgrid[0:37, 0:53]
    np.testing.assert_allclose(maps[0].numpy(), np.stack([xs, ys], -1), atol=1e-9)
    timg = torch.from_numpy(img).permute(2, 0, 1)[None]
    out = remap_torch(timg, maps.float())[0].permute(1, 2, 0).numpy()
    np.testing.assert_array_equal(out, img)
    np.testing.assert_array_equal(remap_cv2(img, to_cv2_maps(maps[0])), img)


def test_remap_backends_agree_on_a_real_image() -> None:
    path = data_path("middlebury2014_q", "Adirondack", "im0.png")
    img = cv2.resize(cv2.imread(str(path)), SIZE, interpolation=cv2.INTER_AREA)
    img = np.ascontiguousarray(img[..., ::-1])
    r = rigs(13, 2, SIZE)[1]  # vertical rig, 4 coefficients
    R1, _, P1, *_ = cv2.stereoRectify(
        r["K1"], r["D1"], r["K2"], r["D2"], SIZE, r["R"], r["T"].reshape(3, 1), alpha=0.0
    )
    maps = undistort_rectify_map(t(r["K1"]), t(r["D1"]), t(R1), t(P1), SIZE).float()
    mx, my = cv2.initUndistortRectifyMap(r["K1"], r["D1"], R1, P1, SIZE, cv2.CV_32FC1)
    opencv = cv2.remap(img, mx, my, cv2.INTER_LINEAR)  # the whole OpenCV chain
    kornia = remap_torch(torch.from_numpy(img).permute(2, 0, 1)[None], maps)[0].permute(1, 2, 0).numpy()
    cv_float = remap_cv2(img, to_cv2_maps(maps[0]))
    cv_fixed = remap_cv2(img, to_cv2_maps(maps[0], fixed_point=True))
    valid = map_valid_mask(maps, SIZE)[0].numpy()
    for name, out in (("kornia", kornia), ("cv2 float", cv_float), ("cv2 fixed", cv_fixed)):
        diff = np.abs(out.astype(int) - opencv.astype(int))[valid]
        print(f"{name}: mean |diff| to cv2.initUndistortRectifyMap+remap {diff.mean():.4f}, max {diff.max()}")
        assert diff.mean() < 0.1 and diff.max() <= 3, name
    # nearest and cubic run on both backends
    for interp in ("nearest", "cubic"):
        a = remap_cv2(img, to_cv2_maps(maps[0], interpolation=interp), interp)
        b = remap_torch(torch.from_numpy(img).permute(2, 0, 1)[None], maps, interp)
        b = b[0].permute(1, 2, 0).numpy()
        inner = valid & np.pad(np.ones((SIZE[1] - 4, SIZE[0] - 4), bool), 2)
        assert np.abs(a.astype(int) - b.astype(int))[inner].mean() < 1.0, interp


def test_all_coefficient_counts_supported() -> None:
    assert set(N_COEFFS) == {0, 4, 5, 8, 12, 14}
    K = t([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    for n in N_COEFFS:
        D = torch.zeros(1, n, dtype=torch.float64)
        if n:
            D[0, 0] = -0.2
        m = undistort_rectify_map(K, D, t(np.eye(3)), K, (100, 80))
        assert torch.isfinite(m).all()
    with pytest.raises(ValueError):
        undistort_rectify_map(K, torch.zeros(1, 6, dtype=torch.float64), t(np.eye(3)), K, (100, 80))


def test_cpu_maps_are_opencvs_and_agree_with_the_torch_maps() -> None:
    # the CPU path (no torch) takes OpenCV's own maps; the Kornia path builds the same in torch
    from stereopipe.rectify.maps import undistort_rectify_map_cv2

    for r in rigs(11, 12, SIZE):
        R1, _, P1, *_ = cv2.stereoRectify(
            r["K1"], r["D1"], r["K2"], r["D2"], SIZE, r["R"], r["T"].reshape(3, 1), alpha=0.0
        )
        cpu = undistort_rectify_map_cv2(r["K1"], r["D1"], R1, P1, SIZE)
        mx, my = cv2.initUndistortRectifyMap(r["K1"], r["D1"], R1, P1, SIZE, cv2.CV_32FC1)
        assert cpu.dtype == np.float32 and cpu.shape == (SIZE[1], SIZE[0], 2)
        np.testing.assert_array_equal(cpu, np.stack([mx, my], -1))
        torch_maps = undistort_rectify_map(t(r["K1"]), t(r["D1"]), t(R1), t(P1), SIZE)[0].numpy()
        valid = map_valid_mask(cpu, SIZE)
        assert np.abs(torch_maps - cpu)[valid].max() < 0.05
