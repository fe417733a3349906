"""Point cloud and mesh from the depth grid against Open3D's k-NN, outlier removal and Poisson, in one run.

    .venv/bin/python benchmarks/bench_cloud_mesh.py [--repeat 3] [--scene Motorcycle] [--ball-pivoting]
                                                    [--skip-timing] [--skip-accuracy]

**Timing** (median of ``--repeat`` interleaved runs after a warm-up, on the frame the default SGM
pipeline's depth stage leaves), on a Middlebury 2014-Q scene and on KITTI 2015 frame 000046:

- cloud: ``PointCloudStage(min_confidence=0.01)`` (the default: grid flying pixels + grid normals)
  against the same stage with ``outliers="statistical", normals="knn"`` (the former default: Open3D
  statistical outlier removal 20 / 2.0 and 30-NN normals); and the two parts alone
  (``flying_pixels`` vs ``remove_statistical_outlier``, ``grid_normals`` vs ``estimate_normals`` +
  orientation) on the same points;
- mesh: ``MeshStage()`` (grid) against ``MeshStage(method="poisson")`` (depth 9) on the default cloud
  (and ball pivoting with ``--ball-pivoting``: tens of seconds).

KITTI ships no calibration here (see ``../shared/data/kitti2015/README.md``): the frame gets a typical
KITTI rig (f = 721.5 px, baseline 0.54 m), which sets the metric scale only; timings do not depend on it.

**Accuracy** on the 10 Middlebury 2014-Q scenes, for the cloud the default SGM pipeline builds (confidence
>= 0.01) with the former Open3D filtering ("before") and with the grid filtering ("after", plus the
``hole_border=False`` variant): the share of cloud points more than 5 % off in depth, the coverage (share
of ground-truth pixels that have a cloud point), the median relative depth error, and the median angle
between the cloud's normals and normals of the ground-truth cloud (30-NN, Open3D). Ground-truth depth is
``baseline * f / (d + doffs)`` from calib.txt; each cloud point is compared at the pixel it came from.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import open3d as o3d

from calib import load_calibration
from calib.formats.middlebury import parse_values
from calib.model import StereoCalibration
from cfpnet.data.disparity_io import read_pfm
from stereopipe import Pipeline, StereoFrame, read_image
from stereopipe.grid import flying_pixels, grid_normals
from stereopipe.mesh import MeshStage, cloud_on_grid
from stereopipe.pointcloud import PointCloudStage

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / ".." / "shared" / "data"
MIDDLEBURY = DATA / "middlebury2014_q"
KITTI = DATA / "kitti2015" / "training"
KITTI_F, KITTI_BASELINE = 721.5377, 0.5327  # a typical KITTI rig (metres); no calib file is vendored

BEFORE = {"min_confidence": 0.01, "outliers": "statistical", "normals": "knn"}
AFTER = {"min_confidence": 0.01}
AFTER_NO_HOLES = {"min_confidence": 0.01, "hole_border": False}


def depth_frame(frame: StereoFrame, method: str = "sgm") -> StereoFrame:
    """``frame`` through the default pipeline's rectify, disparity (``method``) and depth stages."""
    pipe = Pipeline.default(method=method)
    for stage in pipe.stages:
        if stage.name == "pointcloud":
            break
        frame = stage(frame)
    return frame


def middlebury(scene: str, method: str = "sgm") -> tuple[StereoFrame, np.ndarray]:
    """The depth-stage frame of a Middlebury 2014-Q scene (disparity by ``method``) and its ground-truth
    depth (H x W metres, NaN none)."""
    folder = MIDDLEBURY / scene
    vals = parse_values((folder / "calib.txt").read_text(), str(folder / "calib.txt"))
    gt = read_pfm(folder / "disp0GT.pfm")
    with np.errstate(invalid="ignore"):
        gt_z = (vals["baseline"] * vals["cam0"][0, 0] / (gt + vals["doffs"]) / 1000.0).astype(np.float32)
    gt_z[~np.isfinite(gt_z)] = np.nan
    frame = StereoFrame(read_image(folder / "im0.png"), read_image(folder / "im1.png"),
                        load_calibration(folder / "calib.txt"), name=scene)
    return depth_frame(frame, method), gt_z


def kitti() -> StereoFrame:
    """The depth-stage frame of KITTI 2015 000046 with a typical KITTI rig."""
    left = read_image(KITTI / "image_2" / "000046_10.png")
    right = read_image(KITTI / "image_3" / "000046_10.png")
    h, w = left.shape[:2]
    K = np.array([[KITTI_F, 0, 609.5593], [0, KITTI_F, 172.854], [0, 0, 1.0]])
    calib = StereoCalibration(K, np.zeros(5), K, np.zeros(5), np.eye(3), [-KITTI_BASELINE, 0, 0], (w, h),
                              source="typical KITTI rig (benchmark)")
    return depth_frame(StereoFrame(left, right, calib, name="kitti2015/000046"))


def copy_frame(frame: StereoFrame) -> StereoFrame:
    """A shallow copy of ``frame`` with fresh timings, warnings and info, for a stage to fill."""
    return dataclasses.replace(frame, timings={}, warnings=[], info={})


def interleaved(a: Callable[[], object], b: Callable[[], object], repeat: int) -> tuple[float, float]:
    """Median seconds of ``a`` and ``b`` called alternately ``repeat`` times after a warm-up of each."""
    a()
    b()
    ta, tb = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        a()
        t1 = time.perf_counter()
        b()
        t2 = time.perf_counter()
        ta.append(t1 - t0)
        tb.append(t2 - t1)
    return statistics.median(ta), statistics.median(tb)


def timing(label: str, frame: StereoFrame, repeat: int, ball_pivoting: bool) -> None:
    """Print the timing rows of one frame."""
    h, w = frame.points.shape[:2]
    grid_stage, o3d_stage = PointCloudStage(**AFTER), PointCloudStage(**BEFORE)
    cloud_frame = grid_stage(copy_frame(frame))
    n = len(cloud_frame.cloud.points)
    print(f"\n{label} ({w}x{h}, {n} cloud points)")
    print(f"| {'step':46s} | {'grid ms':>9s} | {'Open3D ms':>10s} | {'Open3D / grid':>13s} |")
    print(f"| {'-' * 46} | {'-' * 8}: | {'-' * 9}: | {'-' * 12}: |")

    def row(name: str, ours: float, theirs: float) -> None:
        print(f"| {name:46s} | {ours * 1e3:9.1f} | {theirs * 1e3:10.1f} | {theirs / ours:13.1f} |")

    row("PointCloudStage (default vs statistical+knn)", *interleaved(
        lambda: grid_stage(copy_frame(frame)), lambda: o3d_stage(copy_frame(frame)), repeat))
    mask = np.isfinite(frame.points).all(axis=2) & (np.nan_to_num(frame.confidence) >= 0.01)
    z = np.where(mask, frame.points[..., 2], np.nan)
    base = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(frame.points[mask].astype(np.float64)))
    row("  outliers: flying_pixels vs statistical 20/2", *interleaved(
        lambda: flying_pixels(z, 0.05, True), lambda: base.remove_statistical_outlier(20, 2.0), repeat))

    def knn() -> None:
        c = o3d.geometry.PointCloud(base)
        c.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
        c.orient_normals_towards_camera_location(np.zeros(3))

    row("  normals: grid_normals vs 30-NN + orient", *interleaved(
        lambda: grid_normals(frame.points, mask, 0.05, 5), knn, repeat))
    grid_mesh, poisson = MeshStage(), MeshStage(method="poisson")
    row("MeshStage grid vs poisson (depth 9)", *interleaved(
        lambda: grid_mesh(copy_frame(cloud_frame)), lambda: poisson(copy_frame(cloud_frame)), repeat))
    if ball_pivoting:
        t0 = time.perf_counter()
        MeshStage(method="ball_pivoting")(copy_frame(cloud_frame))
        t_bp = time.perf_counter() - t0
        t_grid = interleaved(lambda: grid_mesh(copy_frame(cloud_frame)), lambda: None, repeat)[0]
        row("MeshStage grid vs ball pivoting (1 run)", t_grid, t_bp)
    m = grid_mesh(copy_frame(cloud_frame)).mesh
    print(f"grid mesh: {len(m.vertices)} vertices, {len(m.triangles)} triangles")


def cloud_errors(frame: StereoFrame, gt_z: np.ndarray, gt_normals: np.ndarray) -> dict[str, float]:
    """>5 % share, coverage, median relative depth error and median normal angle (deg) of ``frame.cloud``."""
    pix, rows = cloud_on_grid(frame.points, frame.cloud)
    pts = np.asarray(frame.cloud.points)
    assert len(pix) == len(pts), "every cloud point comes from a grid pixel"
    z_gt = gt_z.reshape(-1)[pix]
    has = np.isfinite(z_gt)
    rel = np.abs(pts[rows[has], 2] / z_gt[has] - 1)
    out = {"points": float(len(pts)), "off5": float(np.mean(rel > 0.05)),
           "coverage": float(has.sum() / np.isfinite(gt_z).sum()), "median": float(np.median(rel))}
    nrm = np.asarray(frame.cloud.normals)[rows]
    ref = gt_normals.reshape(-1, 3)[pix]
    ok = np.isfinite(ref).all(axis=1)
    cos = np.clip(np.einsum("ij,ij->i", nrm[ok], ref[ok]), -1.0, 1.0)
    out["normal_deg"] = float(np.median(np.degrees(np.arccos(cos))))
    return out


def reference_normals(frame: StereoFrame, gt_z: np.ndarray) -> np.ndarray:
    """H x W x 3 normals of the ground-truth cloud (30-NN, toward the camera), NaN without ground truth."""
    g = frame.geometry
    h, w = gt_z.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    pts = np.stack([(xs - g.cx) * gt_z / g.focal, (ys - g.cy) * gt_z / float(g.P1[1, 1]), gt_z], axis=-1)
    ok = np.isfinite(gt_z)
    c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[ok]))
    c.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
    c.orient_normals_towards_camera_location(np.zeros(3))
    out = np.full((h, w, 3), np.nan)
    out[ok] = np.asarray(c.normals)
    return out


def accuracy() -> None:
    """Print the per-scene accuracy table of the three cloud configurations."""
    configs = {"before": BEFORE, "after": AFTER, "after, no hole border": AFTER_NO_HOLES}
    scenes = sorted(p.name for p in MIDDLEBURY.iterdir() if (p / "calib.txt").is_file())
    results: dict[str, list[dict[str, float]]] = {k: [] for k in configs}
    print("\n| scene | cloud | points | > 5 % off | coverage | median error | normal angle |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
    for scene in scenes:
        frame, gt_z = middlebury(scene)
        gt_normals = reference_normals(frame, gt_z)
        for name, options in configs.items():
            r = cloud_errors(PointCloudStage(**options)(copy_frame(frame)), gt_z, gt_normals)
            results[name].append(r)
            print(f"| {scene} | {name} | {int(r['points'])} | {100 * r['off5']:.1f} % | {100 * r['coverage']:.1f} % "
                  f"| {100 * r['median']:.2f} % | {r['normal_deg']:.1f} deg |")
    print("\n| cloud | worst > 5 % off | mean > 5 % off | worst coverage | mean coverage | worst median error "
          "| mean normal angle |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name, rows in results.items():
        off = [r["off5"] for r in rows]
        cov = [r["coverage"] for r in rows]
        print(f"| {name} | {100 * max(off):.1f} % | {100 * np.mean(off):.1f} % | {100 * min(cov):.1f} % "
              f"| {100 * np.mean(cov):.1f} % | {100 * max(r['median'] for r in rows):.2f} % "
              f"| {np.mean([r['normal_deg'] for r in rows]):.1f} deg |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--scene", default="Motorcycle", help="Middlebury 2014-Q scene for the timings")
    ap.add_argument("--ball-pivoting", action="store_true", help="also time ball pivoting (slow)")
    ap.add_argument("--skip-timing", action="store_true")
    ap.add_argument("--skip-accuracy", action="store_true")
    args = ap.parse_args()
    if not MIDDLEBURY.is_dir():
        raise SystemExit(f"missing {MIDDLEBURY}: this benchmark needs ../shared/data")
    if not args.skip_timing:
        timing(f"Middlebury 2014-Q {args.scene}", middlebury(args.scene)[0], args.repeat, args.ball_pivoting)
        timing("KITTI 2015 000046", kitti(), args.repeat, args.ball_pivoting)
    if not args.skip_accuracy:
        accuracy()


if __name__ == "__main__":
    main()
