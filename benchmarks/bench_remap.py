"""Time and check the ways to apply undistort-rectify maps to a 1280x720 RGB image, in one run.

Options timed (same maps, same image, same thread count for torch and OpenCV):

- ``kornia``: ``kornia.geometry.transform.remap`` on a CPU tensor (uint8 -> float32 -> uint8 round trip
  included, as the torch path of the rectifier does it);
- ``cv2 float32 x/y``: ``cv2.remap`` with two CV_32FC1 maps;
- ``cv2 float32 xy``: ``cv2.remap`` with one CV_32FC2 map (what ``stereopipe.rectify`` uses on CPU);
- ``cv2 fixed-point``: ``cv2.remap`` with CV_16SC2 + CV_16UC1 maps made once by ``cv2.convertMaps``
  (``fixed_point=True`` in ``stereopipe.rectify``).

Accuracy is the absolute difference, in grey levels, from a float64 bilinear reference (torch
``grid_sample`` in float64, rounded to uint8), over pixels whose map lands inside the source image.
One-off costs (building the maps in torch, with ``cv2.initUndistortRectifyMap``, ``cv2.convertMaps``)
are printed too.

Run: ``.venv/bin/python benchmarks/bench_remap.py [--repeat 20] [--threads N]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from calib.rectification import stereo_rectify
from stereopipe.rectify.maps import map_valid_mask, remap_cv2, remap_torch, to_cv2_maps, undistort_rectify_map

W, H = 1280, 720
ROOT = Path(__file__).resolve().parents[1]


def test_image() -> np.ndarray:
    """A real photograph resized to 1280x720 RGB uint8 (Middlebury 2014 Adirondack, else skimage)."""
    path = ROOT / ".." / "shared" / "data" / "middlebury2014_q" / "Adirondack" / "im0.png"
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        from skimage import data

        img = data.stereo_motorcycle()[0][..., ::-1]
    return np.ascontiguousarray(cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)[..., ::-1])


def rig() -> tuple[torch.Tensor, ...]:
    """A 1280x720 rig with noticeable barrel distortion and a 2-degree relative rotation (float64)."""
    K = torch.tensor([[[900.0, 0, 640.5], [0, 900.0, 361.2], [0, 0, 1]]], dtype=torch.float64)
    D = torch.tensor([[-0.25, 0.08, 0.0005, -0.0003, -0.01]], dtype=torch.float64)
    rvec = np.deg2rad([0.8, -1.5, 0.6])
    R = torch.from_numpy(cv2.Rodrigues(rvec)[0])[None]
    T = torch.tensor([[-0.12, 0.002, 0.001]], dtype=torch.float64)
    return K, D, K.clone(), D.clone(), R, T


def timeit(fn, repeat: int) -> float:
    """Median seconds of ``repeat`` calls after one warm-up."""
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def reference_remap(image: np.ndarray, maps: torch.Tensor) -> np.ndarray:
    """Float64 bilinear sampling (zeros outside), rounded to uint8: the accuracy reference."""
    x = torch.from_numpy(image).permute(2, 0, 1)[None].to(torch.float64)
    grid = maps.to(torch.float64).clone()
    grid[..., 0] = grid[..., 0] * 2 / (W - 1) - 1
    grid[..., 1] = grid[..., 1] * 2 / (H - 1) - 1
    out = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return out[0].permute(1, 2, 0).round().clamp(0, 255).to(torch.uint8).numpy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)
    torch.set_num_threads(args.threads)

    image = test_image()
    K1, D1, K2, D2, R, T = rig()
    rect = stereo_rectify(*(a[0].numpy() for a in (K1, D1, K2, D2)), (W, H), R[0].numpy(), T[0].numpy(), alpha=0.0)
    r1, p1 = (torch.from_numpy(a)[None] for a in (rect.R1, rect.P1))

    few = max(3, args.repeat // 5)
    t_map64 = timeit(lambda: undistort_rectify_map(K1, D1, r1, p1, (W, H)), few)
    t_map32 = timeit(
        lambda: undistort_rectify_map(K1.float(), D1.float(), r1.float(), p1.float(), (W, H)),
        few,
    )
    maps = undistort_rectify_map(K1, D1, r1, p1, (W, H)).to(torch.float32)  # 1 x H x W x 2
    k1, d1 = K1[0].numpy(), D1[0].numpy()
    t_cvmap = timeit(lambda: cv2.initUndistortRectifyMap(k1, d1, rect.R1, rect.P1, (W, H), cv2.CV_32FC1), args.repeat)
    map_xy = np.ascontiguousarray(maps[0].numpy())
    map_x, map_y = np.ascontiguousarray(map_xy[..., 0]), np.ascontiguousarray(map_xy[..., 1])
    t_convert = timeit(lambda: to_cv2_maps(maps[0], fixed_point=True), args.repeat)
    fixed = to_cv2_maps(maps[0], fixed_point=True)
    timg = torch.from_numpy(image).permute(2, 0, 1)[None].contiguous()

    def kornia_path() -> np.ndarray:
        return remap_torch(timg, maps)[0].permute(1, 2, 0).numpy()

    def cv_xy1() -> np.ndarray:
        return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    float_maps = to_cv2_maps(maps[0])

    def cv_xy2() -> np.ndarray:
        return remap_cv2(image, float_maps)

    def cv_fixed() -> np.ndarray:
        return remap_cv2(image, fixed)

    options = {
        "kornia (CPU tensor)": kornia_path,
        "cv2 float32 x/y maps": cv_xy1,
        "cv2 float32 xy map": cv_xy2,
        "cv2 fixed-point maps": cv_fixed,
    }
    ref = reference_remap(image, maps)
    valid = map_valid_mask(maps, (W, H))[0].numpy()
    print(
        f"image {W}x{H} RGB uint8, threads={args.threads}, torch {torch.__version__}, cv2 {cv2.__version__}"
    )
    head = ("option", "ms", "x fixed-point", "mean |err|", "max |err|", "% differ")
    print(f"{head[0]:24s} {head[1]:>8s} {head[2]:>14s} {head[3]:>11s} {head[4]:>10s} {head[5]:>9s}")
    results = {}
    for name, fn in options.items():
        results[name] = (timeit(fn, args.repeat), fn())
    base = results["cv2 fixed-point maps"][0]
    for name, (t, out) in results.items():
        err = np.abs(out.astype(np.int16) - ref.astype(np.int16))[valid]
        print(
            f"{name:24s} {t * 1e3:8.2f} {t / base:14.2f} {err.mean():11.5f} {err.max():10d} "
            f"{100 * np.count_nonzero(err) / err.size:9.3f}"
        )
    same = np.array_equal(results["cv2 fixed-point maps"][1], results["cv2 float32 x/y maps"][1])
    print(f"cv2 fixed-point output identical to cv2 float32 maps: {same}")
    print(
        f"one-off: torch maps float64 {t_map64 * 1e3:.1f} ms, float32 {t_map32 * 1e3:.1f} ms; "
        f"cv2.initUndistortRectifyMap {t_cvmap * 1e3:.1f} ms; cv2.convertMaps {t_convert * 1e3:.1f} ms"
    )
    print(
        f"ratio kornia / cv2 fixed-point: {results['kornia (CPU tensor)'][0] / base:.2f}; "
        f"cv2 float32 x/y / fixed-point: {results['cv2 float32 x/y maps'][0] / base:.2f}"
    )


if __name__ == "__main__":
    main()
