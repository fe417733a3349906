"""Build a stereopipe pipeline in Python, run it on the bundled Teddy scene, and use the stages alone.

    .venv/bin/python examples/pipeline_example.py [OUT_DIR]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from calib.io import load_calibration
from stereopipe import Pipeline, StereoFrame, read_image
from stereopipe.depth import DepthStage
from stereopipe.export import write_cloud
from stereopipe.matchers import DisparityStage, SGMMatcher
from stereopipe.pointcloud import PointCloudStage
from stereopipe.rectify import RectifyStage

HERE = Path(__file__).resolve().parent / "teddy"


def main(out_dir: Path) -> None:
    calib = load_calibration(HERE / "calib.txt")  # Middlebury calib.txt: baseline mm -> m
    frame = StereoFrame(read_image(HERE / "im0.png"), read_image(HERE / "im1.png"), calib, name="teddy")

    # A pipeline of explicit stages; each one is a plain object that can also run alone.
    pipeline = Pipeline(
        [
            RectifyStage(),  # already-rectified input: passes through without resampling
            DisparityStage(SGMMatcher(mode="sgbm_3way", lr_check=True)),
            DepthStage(z_range=(0.5, 5.0)),  # metres
            PointCloudStage(voxel_size=0.002),
        ]
    )
    frame = pipeline(frame)

    valid = np.isfinite(frame.disparity)
    print(f"pipeline: {pipeline}")
    print(f"valid disparity: {valid.mean() * 100:.1f}%   median depth: {np.nanmedian(frame.depth):.3f} m")
    print("timings (s): " + ", ".join(f"{k} {v:.3f}" for k, v in frame.timings.items()))
    print(f"point cloud: {len(frame.cloud.points)} points")
    out_dir.mkdir(parents=True, exist_ok=True)
    write_cloud(frame.cloud, out_dir / "teddy_cloud.ply")
    print(f"wrote {out_dir / 'teddy_cloud.ply'}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("out"))
