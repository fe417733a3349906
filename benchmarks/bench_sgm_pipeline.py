"""Time the SGM pipeline per stage on a 1280x720 pair against bare OpenCV doing the same work, in one run.

The pair: Middlebury 2014 Motorcycle (quarter size, from the shared real data) resized to 1280x720, then
*un*-rectified through a synthetic calibration with strong distortion (k1 = -0.25) and a 2-degree
relative rotation, so that rectification has real remapping to do. (Each raw pixel takes the
colour of its rectified position under that calibration, computed with ``cv2.undistortPoints``.)

Stages (median of ``--repeat`` runs after a warm-up; the one-off map building is reported
separately for both sides):

| stage | stereopipe | bare OpenCV / Open3D |
| --- | --- | --- |
- rectify: ``stereopipe.rectify.RectifyStage`` (maps cached) against ``cv2.remap`` x2 with
  ``cv2.initUndistortRectifyMap`` fixed-point maps;
- disparity: ``DisparityStage(SGMMatcher())`` (defaults: 3-way SGBM, border padding, hole filling,
  confidence) against ``cv2.StereoSGBM`` with the same SGBM parameters on the same edge-replicated
  widening (``cv2.copyMakeBorder``), cropped back, ``/16`` to float; with the default
  ``photometric="auto"`` both sides also match the local-contrast normalised pair
  (``stereopipe.matchers.photometric.normalize_contrast``) and keep the pass with more matches;
- depth: ``DepthStage`` (numpy on the CPU, depth + points) against ``cv2.reprojectImageTo3D``;
- pointcloud: ``PointCloudStage`` (colours, outlier removal, normals) against the same Open3D calls
  on ``reprojectImageTo3D``'s valid points.

Run: ``.venv/bin/python benchmarks/bench_sgm_pipeline.py [--repeat 5] [--threads N]``
"""

from __future__ import annotations

import argparse
import re
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import torch
from bench_cloud_mesh import interleaved  # median times of two calls, alternated

from calib.model import StereoCalibration
from stereopipe.depth import DepthStage
from stereopipe.frame import StereoFrame
from stereopipe.matchers import DisparityStage, SGMMatcher
from stereopipe.matchers.photometric import normalize_contrast
from stereopipe.pointcloud import PointCloudStage

W, H = 1280, 720
ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / ".." / "shared" / "data" / "middlebury2014_q" / "Motorcycle"


def synthetic_rig() -> StereoCalibration:
    """A 1280x720 rig with barrel distortion and a small relative rotation; baseline from Motorcycle."""
    text = (SCENE / "calib.txt").read_text()
    baseline_mm = float(re.search(r"baseline\s*=\s*([\d.]+)", text).group(1))
    K1 = np.array([[1000.0, 0, 642.3], [0, 1000.0, 358.7], [0, 0, 1]])
    K2 = np.array([[1004.0, 0, 636.1], [0, 1004.0, 362.4], [0, 0, 1]])
    D1 = np.array([-0.25, 0.08, 0.0005, -0.0003, -0.01])
    D2 = np.array([-0.24, 0.07, -0.0004, 0.0002, -0.008])
    R = cv2.Rodrigues(np.deg2rad([0.8, -1.5, 0.6]))[0]
    T = np.array([-baseline_mm / 1000.0, 0.002, 0.001])
    return StereoCalibration(K1, D1, K2, D2, R, T, (W, H), source="synthetic benchmark rig")


def make_pair(calib: StereoCalibration) -> tuple[np.ndarray, np.ndarray, int]:
    """Raw (distorted, unrectified) 1280x720 RGB pair and the disparity range after rectification."""
    ims = []
    for name in ("im0.png", "im1.png"):
        img = cv2.imread(str(SCENE / name), cv2.IMREAD_COLOR)
        if img is None:
            raise SystemExit(f"missing {SCENE / name}: this benchmark needs ../shared/data")
        ims.append(cv2.resize(img, (W, H), interpolation=cv2.INTER_CUBIC)[..., ::-1].copy())
    R1, R2, P1, P2, *_ = cv2.stereoRectify(
        calib.K1, calib.D1, calib.K2, calib.D2, (W, H), calib.R, calib.T.reshape(3, 1)
    )
    grid = np.stack(np.meshgrid(np.arange(W), np.arange(H)), axis=-1).reshape(-1, 1, 2).astype(np.float64)
    raws = []
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-6)
    for img, K, D, Rr, P in ((ims[0], calib.K1, calib.D1, R1, P1), (ims[1], calib.K2, calib.D2, R2, P2)):
        rect = cv2.undistortPoints(grid, K, D, None, Rr, P, crit).reshape(H, W, 2).astype(np.float32)
        raws.append(
            cv2.remap(img, rect[..., 0], rect[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        )
    text = (SCENE / "calib.txt").read_text()
    ndisp_q = int(re.search(r"ndisp\s*=\s*(\d+)", text).group(1))
    return raws[0], raws[1], int(np.ceil(ndisp_q * W / 741 * 1.1))


def project_rectifier() -> tuple[Callable[[StereoFrame], StereoFrame], str]:
    """The project's rectify stage."""
    from stereopipe.rectify import RectifyStage

    return RectifyStage(), "RectifyStage"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", type=int, default=0, help="torch/OpenCV threads (0: library defaults)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
        cv2.setNumThreads(args.threads)
    calib = synthetic_rig()
    left, right, ndisp = make_pair(calib)

    # --- stereopipe: one pass to get every stage's input frame --------------------------------------
    t0 = time.perf_counter()
    rectify, rectify_kind = project_rectifier()
    raw_frame = StereoFrame(left=left, right=right, calibration=calib)
    frame = rectify(copy_frame(raw_frame))  # builds and caches the maps
    ours_once = time.perf_counter() - t0
    matcher = SGMMatcher()
    stages = [
        ("rectify", rectify),
        ("disparity", DisparityStage(matcher, max_disparity=ndisp)),
        ("depth", DepthStage()),
        # the same work as the bare Open3D side: statistical outlier removal and k-NN normals (the grid
        # defaults are timed against these in benchmarks/bench_cloud_mesh.py), on the same points: SGBM's
        # matched pixels (the default threshold drops the hole-filled ones, which the bare side never has)
        ("pointcloud", PointCloudStage(min_confidence="auto", outliers="statistical", normals="knn")),
    ]
    inputs: dict[str, StereoFrame] = {}
    frame = raw_frame
    for name, stage in stages:
        inputs[name] = frame
        frame = stage(copy_frame(frame))
    geometry = frame.geometry

    # --- bare OpenCV / Open3D ----------------------------------------------------------------------
    t0 = time.perf_counter()
    R1, R2, P1, P2, Q, *_ = cv2.stereoRectify(
        calib.K1, calib.D1, calib.K2, calib.D2, (W, H), calib.R, calib.T.reshape(3, 1)
    )
    m1 = cv2.initUndistortRectifyMap(calib.K1, calib.D1, R1, P1, (W, H), cv2.CV_16SC2)
    m2 = cv2.initUndistortRectifyMap(calib.K2, calib.D2, R2, P2, (W, H), cv2.CV_16SC2)
    cv_once = time.perf_counter() - t0
    rng = matcher.search_range(W, geometry, ndisp)
    sgbm = matcher.create(rng, channels=3)
    state: dict[str, object] = {}

    def cv_rectify() -> None:
        state["l"] = cv2.remap(left, m1[0], m1[1], cv2.INTER_LINEAR)
        state["r"] = cv2.remap(right, m2[0], m2[1], cv2.INTER_LINEAR)

    # the default SGM matches the left band SGBM leaves unmatched (SGMParams.pad_border): the same work
    # bare is SGBM on images widened by repeated edge columns, cropped back
    before = max(0, rng.min_disparity + rng.num_disparities) if matcher.params.pad_border else 0
    after = max(0, -rng.min_disparity) if matcher.params.pad_border else 0

    # with photometric="auto" (the default) SGBM also matches the local-contrast normalised pair and
    # keeps the pass with more matches: the same work bare is that normalisation and a second SGBM pass
    inputs_of = {"raw": lambda im: im, "normalized": normalize_contrast}
    kinds = list(inputs_of) if matcher.params.photometric == "auto" else [matcher.params.photometric]

    def cv_sgbm() -> None:
        best = None
        for kind in kinds:
            wide = [cv2.copyMakeBorder(inputs_of[kind](state[k]), 0, 0, before, after, cv2.BORDER_REPLICATE)
                    for k in ("l", "r")]
            d = sgbm.compute(*wide)[:, before : before + W]
            n = int(np.count_nonzero(d >= 16 * rng.min_disparity))
            if best is None or n > best[0]:
                best = (n, d)
        state["d"] = best[1].astype(np.float32) / 16.0

    def cv_reproject() -> None:
        state["p"] = cv2.reprojectImageTo3D(state["d"], Q)

    def o3d_cloud() -> None:
        valid = (state["d"] >= rng.min_disparity) & np.isfinite(state["p"]).all(axis=-1)
        c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(state["p"][valid].astype(np.float64)))
        c.colors = o3d.utility.Vector3dVector(state["l"][valid].astype(np.float64) / 255.0)
        c, _ = c.remove_statistical_outlier(20, 2.0)
        c.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
        c.orient_normals_towards_camera_location(np.zeros(3))
        state["cloud"] = c

    bare = {"rectify": cv_rectify, "disparity": cv_sgbm, "depth": cv_reproject, "pointcloud": o3d_cloud}
    for fn in bare.values():  # one pass so that every stage has its input
        fn()

    ours: dict[str, float] = {}
    cv: dict[str, float] = {}
    for name, stage in stages:
        ours[name], cv[name] = interleaved(
            lambda stage=stage, name=name: stage(copy_frame(inputs[name])), bare[name], args.repeat
        )

    # --- report -----------------------------------------------------------------------------------
    print(
        f"pair {W}x{H} (Motorcycle-Q resized, synthetic distorted rig), disparities "
        f"{rng.min_disparity}..{rng.max_disparity}, median of {args.repeat} interleaved runs, "
        f"torch threads {torch.get_num_threads()}, OpenCV threads {cv2.getNumThreads()}"
    )
    print(f"rectifier: {rectify_kind}")
    print(
        f"one-off maps: stereopipe {ours_once * 1000:.0f} ms (incl. first remap), "
        f"OpenCV {cv_once * 1000:.0f} ms"
    )
    print(f"{'stage':12s} {'stereopipe ms':>14s} {'bare ms':>10s} {'ratio':>7s}")
    for name in ours:
        print(f"{name:12s} {ours[name] * 1000:14.1f} {cv[name] * 1000:10.1f} {ours[name] / cv[name]:7.2f}")
    so, sc = sum(ours.values()), sum(cv.values())
    print(f"{'total':12s} {so * 1000:14.1f} {sc * 1000:10.1f} {so / sc:7.2f}")
    o3, c3 = so - ours["pointcloud"], sc - cv["pointcloud"]
    print(f"{'w/o cloud':12s} {o3 * 1000:14.1f} {c3 * 1000:10.1f} {o3 / c3:7.2f}")
    info = frame.info["disparity"]
    print(
        f"SGM density: raw {100 * info['density_raw']:.1f} %, "
        f"after hole filling {100 * info['density']:.1f} %; "
        f"cloud points: stereopipe {len(frame.cloud.points)}, bare {len(state['cloud'].points)}; "
        f"median depth {frame.info['depth']['median']:.2f} m"
    )


def copy_frame(frame: StereoFrame) -> StereoFrame:
    """A shallow copy with fresh info / timings / warnings (arrays are shared, stages replace them)."""
    f = StereoFrame(**{k: getattr(frame, k) for k in frame.__dataclass_fields__})
    f.info, f.timings, f.warnings = dict(frame.info), {}, list(frame.warnings)
    return f


if __name__ == "__main__":
    main()
