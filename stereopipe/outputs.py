"""Writing a processed frame's outputs into a folder (the staging folder of an output transaction:
:mod:`stereopipe.output_dir` makes them appear together, or not at all)."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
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


#: Files :func:`write_frame_outputs` writes for every frame, whatever its stages (a run checks the output
#: folder for a user's file under these names before any work).
ALWAYS_WRITTEN = ("rectified_left.png", "rectified_right.png", "report.json", "report.html")


def _run_all(jobs: list[Callable[[], object]], workers: int) -> None:
    """Call each job, in up to ``workers`` threads (PNG/PLY encoding releases the GIL); the first
    exception is raised once every job has ended."""
    if workers <= 1 or len(jobs) < 2:
        for job in jobs:
            job()
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="stereopipe-files") as pool:
        futures = [pool.submit(job) for job in jobs]
    for future in futures:
        future.result()


def _write_all(frame: StereoFrame, report: dict[str, Any], d: Path, ascii_ply: bool,
               gt: np.ndarray | None = None, cloud_format: str = "ply", mesh_format: str = "ply",
               plotly_js: str | None = None, workers: int = 1) -> None:
    from stereopipe import export
    from stereopipe.export.geometry import write_camera_info, write_pinhole_intrinsic, write_rectification_yml
    from stereopipe.htmlreport import write_frame_report

    jobs: list[Callable[[], object]] = []
    names: list[str] = []

    def add(name: str, write: Callable[..., object], *args: Any, **kwargs: Any) -> None:
        """Queue ``write(*args, d / name, **kwargs)``."""
        jobs.append(partial(write, *args, d / name, **kwargs))
        names.append(name)

    left = frame.rectified_left if frame.rectified_left is not None else frame.left
    right = frame.rectified_right if frame.rectified_right is not None else frame.right
    add("rectified_left.png", export.write_image, left)
    add("rectified_right.png", export.write_image, right)
    vmax = None
    if frame.disparity is not None:
        add("disparity.pfm", export.write_disparity, frame.disparity)
        add("disparity.png", export.write_disparity, frame.disparity)
        finite = frame.disparity[np.isfinite(frame.disparity)]
        vmax = float(np.percentile(finite, 99.5)) if finite.size else None
        add("disparity_color.png", export.write_disparity_preview, frame.disparity, max_disparity=vmax)
    if frame.depth is not None:
        add("depth.npy", export.write_depth, frame.depth)
        add("depth.png", export.write_depth, frame.depth)
    if frame.cloud is not None:
        add(f"cloud.{cloud_format}", export.write_cloud, frame.cloud, ascii=ascii_ply)
    if frame.mesh is not None:
        add(f"mesh.{mesh_format}", export.write_mesh, frame.mesh, ascii=ascii_ply)
    if frame.geometry is not None:  # how to map the outputs back, for other tools
        add("rectification.yml", write_rectification_yml, frame.geometry)
        add("camera_info_left.yaml", write_camera_info, frame.geometry, 0)
        add("camera_info_right.yaml", write_camera_info, frame.geometry, 1)
        add("camera_intrinsic.json", write_pinhole_intrinsic, frame.geometry)
    comparison = frame.comparison
    if comparison is not None:
        for name, result in comparison.results.items():
            add(f"disparity_{name}.pfm", export.write_disparity, result.disparity)
            add(f"disparity_{name}_color.png", export.write_disparity_preview, result.disparity, max_disparity=vmax)
        if comparison.differs is not None:
            agree = np.zeros((*comparison.differs.shape, 3), np.uint8)
            agree[comparison.both_valid] = (0, 160, 0)
            agree[comparison.differs] = (255, 0, 0)
            add("agreement.png", export.write_image, agree)
    jobs.append(partial(write_json, d / "report.json", report))
    names.append("report.json")
    # the page first: it is the longest job (its figures are encoded in Python); it links the other files
    jobs.insert(0, partial(write_frame_report, frame, report, d / "report.html", gt=gt, plotly_js=plotly_js,
                           files=names))
    _run_all(jobs, workers)


def write_frame_outputs(
    frame: StereoFrame, report: dict[str, Any], folder: Path, ascii_ply: bool = False,
    gt: np.ndarray | None = None, cloud_format: str = "ply", mesh_format: str = "ply",
    plotly_js: str | None = None, workers: int = 1,
) -> list[Path]:
    """Write every output of ``frame`` into ``folder`` (created if needed); returns the paths.

    ``folder`` is normally inside an :class:`~stereopipe.output_dir.OutputTransaction`'s staging folder,
    which makes the whole set appear in the output folder at once (or not at all).

    Files: rectified_left/right.png, disparity.pfm, disparity.png (KITTI uint16), disparity_color.png,
    depth.npy (float32 m, NaN invalid), depth.png (uint16 mm, 0 invalid), cloud.<cloud_format> (ply:
    binary float32, ``ascii_ply`` for text; pcd; xyz), mesh.<mesh_format> (ply, obj or glb, which is
    y up; when a mesh stage ran), with a calibration also rectification.yml (OpenCV FileStorage: R1 R2
    P1 P2 Q, image size, baseline), camera_info_left/right.yaml (ROS, the rectified cameras) and
    camera_intrinsic.json (Open3D ``PinholeCameraIntrinsic`` of the rectified left camera:
    :mod:`stereopipe.export.geometry`), report.json, report.html (:func:`stereopipe.htmlreport.write_frame_report`; with
    ``gt``, the ground-truth disparity, its error maps); in compare mode also
    disparity_<matcher>.pfm/_color.png and agreement.png (green: both agree within the threshold, red: they
    differ). ``plotly_js``: the relative URL of a shared plotly.js that report.html loads (a sequence's
    one copy); by default report.html embeds it. ``workers``: write that many files at a time (threads).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    _write_all(frame, report, folder, ascii_ply, gt, cloud_format, mesh_format, plotly_js, workers)
    return sorted(folder.iterdir())
