"""How clean the default point cloud is, per matcher, on the 10 Middlebury 2014-Q scenes (issue 9, point 4).

    .venv/bin/python benchmarks/cloud_accuracy.py [--method fusion sgm] [--thresholds auto 0.3 0.5 0.7]

For each scene and matcher: the pipeline's rectify, disparity and depth stages
(``bench_cloud_mesh.middlebury``), then the default
``PointCloudStage`` with each confidence threshold (``auto``: the one the matcher advises, the default).
Per cloud: the share of its points more than 5 % off in depth, the coverage (share of ground-truth pixels
with a cloud point) and the median relative depth error, each point compared with the ground-truth depth
at its own pixel (``bench_cloud_mesh.cloud_errors``). Targets of issue 9 for the default options, worst
scene: at most 3 % off, at least 70 % coverage, median below 1 %.
"""

from __future__ import annotations

import argparse
import dataclasses
import warnings

import numpy as np
from bench_cloud_mesh import MIDDLEBURY, cloud_errors, middlebury

from stereopipe.errors import EmptyResultError
from stereopipe.pointcloud import PointCloudStage


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", nargs="+", default=["fusion", "sgm"])
    ap.add_argument("--thresholds", nargs="+", default=["auto"])
    args = ap.parse_args()
    thresholds = [t if t == "auto" else float(t) for t in args.thresholds]
    scenes = sorted(p for p in MIDDLEBURY.iterdir() if (p / "calib.txt").is_file())
    results: dict[tuple[str, object], list[dict[str, float]]] = {}
    print("| scene | matcher | threshold | points | > 5 % off | coverage | median error |")
    print("| --- | --- | --- | ---: | ---: | ---: | ---: |")
    for folder in scenes:
        for method in args.method:
            frame, gt_z = middlebury(folder.name, method)
            normals = np.full((*gt_z.shape, 3), np.nan)  # normal angles are not this script's question
            for t in thresholds:
                stage = PointCloudStage(min_confidence=t)
                try:
                    out = stage(dataclasses.replace(frame, timings={}, warnings=[], info=dict(frame.info)))
                except EmptyResultError:  # every pixel below the threshold: a cloud that covers nothing
                    results.setdefault((method, t), []).append({"points": 0, "off5": 0.0, "coverage": 0.0,
                                                                "median": float("nan")})
                    print(f"| {folder.name} | {method} | {t} | 0 | — | 0.0 % | — |", flush=True)
                    continue
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    r = cloud_errors(out, gt_z, normals)
                used = out.info["pointcloud"]["min_confidence"]
                results.setdefault((method, t), []).append(r)
                print(f"| {folder.name} | {method} | {t} ({used:g}) | {int(r['points'])} | {100 * r['off5']:.1f} % "
                      f"| {100 * r['coverage']:.1f} % | {100 * r['median']:.2f} % |", flush=True)
    print("\n| matcher | threshold | worst > 5 % off | mean > 5 % off | worst coverage | mean coverage "
          "| worst median error |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
    for (method, t), rows in results.items():
        off, cov = [r["off5"] for r in rows], [r["coverage"] for r in rows]
        print(f"| {method} | {t} | {100 * max(off):.1f} % | {100 * np.mean(off):.1f} % | {100 * min(cov):.1f} % "
              f"| {100 * np.mean(cov):.1f} % | {100 * np.nanmax([r['median'] for r in rows]):.2f} % |")


if __name__ == "__main__":
    main()
