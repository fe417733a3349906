"""Writing a processed frame's outputs: all into a staging folder, then moved into place.

A failure while writing (disk full, an unwritable folder, an empty result) leaves the output folder
as it was: no half-written file and no partial set of outputs.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from stereopipe.export.atomic import atomic_path
from stereopipe.frame import StereoFrame
from stereopipe.jsonsafe import to_json


def write_json(path: Path, data: Any) -> None:
    """Write strict JSON atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(to_json(data))


def _write_all(frame: StereoFrame, report: dict[str, Any], d: Path, ascii_ply: bool) -> None:
    from stereopipe import export

    left = frame.rectified_left if frame.rectified_left is not None else frame.left
    right = frame.rectified_right if frame.rectified_right is not None else frame.right
    export.write_image(left, d / "rectified_left.png")
    export.write_image(right, d / "rectified_right.png")
    if frame.disparity is not None:
        export.write_disparity(frame.disparity, d / "disparity.pfm")
        export.write_disparity(frame.disparity, d / "disparity.png")
        finite = frame.disparity[np.isfinite(frame.disparity)]
        vmax = float(np.percentile(finite, 99.5)) if finite.size else None
        export.write_disparity_preview(frame.disparity, d / "disparity_color.png", max_disparity=vmax)
    if frame.depth is not None:
        export.write_depth(frame.depth, d / "depth.npy")
        export.write_depth(frame.depth, d / "depth.png")
    if frame.cloud is not None:
        export.write_cloud(frame.cloud, d / "cloud.ply", ascii=ascii_ply)
    if frame.mesh is not None:
        export.write_mesh(frame.mesh, d / "mesh.ply", ascii=ascii_ply)
    comparison = frame.comparison
    if comparison is not None:
        for name, result in comparison.results.items():
            export.write_disparity(result.disparity, d / f"disparity_{name}.pfm")
            export.write_disparity_preview(result.disparity, d / f"disparity_{name}_color.png", max_disparity=vmax)
        if comparison.differs is not None:
            agree = np.zeros((*comparison.differs.shape, 3), np.uint8)
            agree[comparison.both_valid] = (0, 160, 0)
            agree[comparison.differs] = (255, 0, 0)
            export.write_image(agree, d / "agreement.png")
    write_json(d / "report.json", report)


def write_frame_outputs(
    frame: StereoFrame, report: dict[str, Any], out_dir: Path, ascii_ply: bool = False
) -> list[Path]:
    """Write every output of ``frame`` into ``out_dir`` (created if needed); returns the paths.

    Files: rectified_left/right.png, disparity.pfm, disparity.png (KITTI uint16), disparity_color.png,
    depth.npy (float32 m, NaN invalid), depth.png (uint16 mm, 0 invalid), cloud.ply, mesh.ply (when
    a mesh stage ran), report.json; in compare mode also disparity_<matcher>.pfm/_color.png and agreement.png
    (green: both agree within the threshold, red: they differ).
    """
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.staging-", dir=out_dir.parent))
    try:
        _write_all(frame, report, staging, ascii_ply)
        out_dir.mkdir(exist_ok=True)
        written = []
        for f in sorted(staging.iterdir()):
            if f.name.startswith("."):
                continue
            os.replace(f, out_dir / f.name)
            written.append(out_dir / f.name)
        return written
    finally:
        with contextlib.suppress(OSError):
            shutil.rmtree(staging)
