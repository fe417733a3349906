"""Running the pipeline over frames and writing the outputs (what the CLI calls).

One loop, :func:`process_sources`, runs over :class:`stereopipe.sources.FrameSource` objects from any
producer (image file pairs, a ROS bag, a video); :func:`process_pairs` is that loop over image files.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from contextlib import closing
from pathlib import Path
from typing import Any

import numpy as np

from calib.image_file import DEFAULT_MAX_PIXELS
from calib.model import StereoCalibration
from stereopipe.config import ProcessConfig
from stereopipe.errors import InputError
from stereopipe.frame import StereoFrame
from stereopipe.images import read_image
from stereopipe.pipeline import Pipeline
from stereopipe.sources import FrameSource
from stereopipe.sources.files import RESERVED_NAMES, file_pair_sources, frame_folders
from stereopipe.streaming import FrameStream, Job, Step, ordered_map, usable_cpus

__all__ = ["RESERVED_NAMES", "first_image_size", "frame_folders", "frame_from_images", "is_user_error",
           "load_frame", "process_pairs", "process_sources"]


def frame_from_images(
    calibration: StereoCalibration, left: np.ndarray, right: np.ndarray, name: str, rescale: bool = False,
    labels: tuple[str, str] = ("the left image", "the right image"),
) -> StereoFrame:
    """A :class:`StereoFrame` of two decoded images, checked against each other and the calibration.

    Raises:
        InputError: images of different sizes, or a size that does not match the calibration (unless
            ``rescale``, which applies ``StereoCalibration.scaled``); ``labels`` name the images.
    """
    if left.shape != right.shape:
        raise InputError(
            f"{labels[0]} is {left.shape[1]}x{left.shape[0]} but {labels[1]} is "
            f"{right.shape[1]}x{right.shape[0]}: a stereo pair needs images of the same size"
        )
    size = (left.shape[1], left.shape[0])
    if tuple(calibration.image_size) != size:
        if not rescale:
            cw, ch = calibration.image_size
            raise InputError(
                f"{labels[0]} is {size[0]}x{size[1]} but the calibration ({calibration.source or 'CALIB'}) is "
                f"for {cw}x{ch} images: pass --rescale-calibration to scale the intrinsics "
                f"(StereoCalibration.scaled) if the images were only resized"
            )
        calibration = calibration.scaled(size)
    return StereoFrame(left=left, right=right, calibration=calibration, name=name)


def load_frame(
    calibration: StereoCalibration, left_path: Path, right_path: Path, rescale: bool = False,
    max_pixels: int = DEFAULT_MAX_PIXELS,
) -> StereoFrame:
    """Read a pair and check it against the calibration (:func:`frame_from_images`).

    Raises:
        InputError: unreadable images, images of different sizes, or a size that does not match
            the calibration (unless ``rescale``, which applies ``StereoCalibration.scaled``).
    """
    left, right = read_image(left_path, max_pixels), read_image(right_path, max_pixels)
    return frame_from_images(calibration, left, right, Path(left_path).stem, rescale,
                             labels=(str(left_path), str(right_path)))


def _frame_summary(frame: StereoFrame, report: dict[str, Any], folder: str | None = None,
                   info: Mapping[str, Any] | None = None) -> dict[str, Any]:
    depth = report.get("depth_stats_m") or {}
    summary = {
        "name": frame.name,
        "status": "ok",
        "method": report.get("method"),
        "valid_fraction": report.get("valid_fraction", 0.0),
        "filled_fraction": report.get("filled_fraction", 0.0),
        "median_depth_m": depth.get("median", float("nan")),
        "cloud_points": report.get("cloud_points", 0),
        "warnings": list(frame.warnings),
        "timings": dict(frame.timings),
        "reason": (report.get("disparity") or {}).get("reason") if isinstance(report.get("disparity"), dict)
        else None,
    }
    if folder is not None:
        summary["folder"] = folder
    summary.update(info or {})
    return summary


def first_image_size(pairs: list[tuple[Path, Path]]) -> tuple[int, int] | None:
    """(width, height) from the header of the first left image that has a readable one (None if none)."""
    from calib.image_file import header_size_of

    for left, _right in pairs:
        size = header_size_of(left)
        if size is not None:
            return size
    return None


def process_pairs(
    calib_path: Path, pairs: list[tuple[Path, Path]], out_dir: Path, config: ProcessConfig | None = None,
    *, pipeline: Pipeline | None = None,
) -> dict[str, Any]:
    """Process pairs of image files with one pipeline built from ``config`` (:func:`process_sources`).

    A single pair writes into ``out_dir`` and its errors propagate; a sequence writes one sub-folder per
    frame, named after the left image and made distinct by :func:`frame_folders`, plus
    ``out_dir/report.json``. Each image is decoded once. ``pipeline``: as in :func:`process_sources`.

    Returns:
        ``{"frames": [...], "processed": n, "failed": n, ...}``.
    """
    from calib.io import load_calibration

    config = config if config is not None else ProcessConfig()
    if config.gt is not None and len(pairs) > 1:
        raise InputError("--gt applies to a single pair, not a sequence")

    def calibration() -> StereoCalibration:
        return load_calibration(calib_path, image_size=first_image_size(pairs), units=config.calib_units,
                                square_size=config.square_size)

    return process_sources(calibration, file_pair_sources(pairs, config.max_pixels), out_dir, config,
                           single=len(pairs) == 1, total=len(pairs), run_info={"calibration": str(calib_path)},
                           pipeline=pipeline)


def process_sources(
    calibration: StereoCalibration | Callable[[], StereoCalibration],
    sources: Iterable[FrameSource],
    out_dir: Path,
    config: ProcessConfig | None = None,
    *,
    single: bool = False,
    total: int | Callable[[], int | None] | None = None,
    run_info: Mapping[str, Any] | Callable[[], Mapping[str, Any]] | None = None,
    pipeline: Pipeline | None = None,
) -> dict[str, Any]:
    """Run one pipeline, built from ``config``, over frames from any producer (rectification maps are
    computed once).

    The outputs are written all-or-nothing (:mod:`stereopipe.output_dir`): the output folder is checked
    and locked before any work (``calibration`` is called, and ``sources`` iterated, only then), and the
    run's files appear in it together when the run succeeds. With ``single`` the one frame writes into
    ``out_dir`` and its error propagates. Otherwise each frame writes into ``out_dir/<source.folder>``
    and ``out_dir/report.json`` holds each frame's status: a failing frame (unreadable, a size the
    calibration does not fit, a matcher failure) is reported and skipped; when every frame fails, or there
    is none, nothing is written and :class:`InputError` is raised.

    A sequence's frames overlap (``config.overlap``, the default, where the process may use more than one
    CPU): decoding and each stage run in threads of their own (:class:`stereopipe.streaming.FrameStream`)
    while two threads write the frames before (:func:`stereopipe.streaming.ordered_map`), in order, with the
    same outputs and report as one frame after another; the summary gives ``frames_per_second``.

    Args:
        calibration: the rig, or a function returning it (called inside the transaction).
        sources: the frames; iterated once, lazily (a producer may read its input as it goes).
        total: the number of frames for the progress bar, or a function returning it (called after
            ``calibration``; default: ``len(sources)`` where it has one).
        run_info: fields added to the summary (a function is called after the last frame, so a producer
            can report what it counted while iterating).
        pipeline: a pipeline built from ``config.pipeline`` to use instead of building one (a batch
            worker builds one for all its rows; its stages keep their caches and loaded networks).

    Returns:
        ``{"frames": [...], "processed": n, "failed": n, "total_s": s, "frames_per_second": f,
        "overlap": bool, **run_info}`` (a single pair: ``frames``, ``processed``, ``failed``).
    """
    from stereopipe.output_dir import OutputTransaction
    from stereopipe.outputs import ALWAYS_WRITTEN, write_frame_outputs, write_json
    from stereopipe.report import frame_report
    from stereopipe.signals import deferred_signals

    config = config if config is not None else ProcessConfig()
    # -o problems are found here, before any work; so is a user's file under a name every pair writes
    # (the commit checks every name again)
    transaction = OutputTransaction(out_dir, names=ALWAYS_WRITTEN if single else ())
    with transaction as staging:
        calib = calibration() if callable(calibration) else calibration
        if pipeline is None:
            with deferred_signals():  # torch and the weights load here; a signal waits until they have
                pipeline = Pipeline.from_config(config.pipeline)
        rescale = config.rescale_calibration

        if single:
            gt = None
            if config.gt is not None:
                from cfpnet.data.disparity_io import read_disparity

                gt = read_disparity(config.gt, scale=config.gt_scale)
            source = next(iter(sources))
            frame = frame_from_images(calib, *source.read(), source.name, rescale, source.labels)
            frame = pipeline(frame)
            report = frame_report(frame, gt=gt)
            write_frame_outputs(frame, report, staging, ascii_ply=config.ascii_ply, gt=gt,
                                cloud_format=config.cloud_format, mesh_format=config.mesh_format,
                                workers=min(2, usable_cpus()))  # a sequence writes two frames at a time instead
            return {"frames": [_frame_summary(frame, report)], "processed": 1, "failed": 0}
        if config.gt is not None:
            raise InputError("--gt applies to a single pair, not a sequence")

        from tqdm import tqdm

        if callable(total):
            total = total()
        elif total is None and hasattr(sources, "__len__"):
            total = len(sources)  # type: ignore[arg-type]
        from stereopipe.htmlreport import PLOTLY_JS_NAME, write_plotly_js

        write_plotly_js(staging)  # one plotly.js for every frame's report.html, loaded by a relative URL
        frames: list[dict[str, Any]] = []

        def decode(source: FrameSource) -> StereoFrame:
            return frame_from_images(calib, *source.read(), source.name, rescale, source.labels)

        def write(job: Job[FrameSource]) -> dict[str, Any]:
            """Write one frame's folder; its summary (a failed one, with the folder removed, on an error)."""
            source = job.item
            try:
                if job.error is not None:
                    raise job.error
                frame = job.value
                report = frame_report(frame)
                write_frame_outputs(frame, report, staging / source.folder, ascii_ply=config.ascii_ply,
                                    cloud_format=config.cloud_format, mesh_format=config.mesh_format,
                                    plotly_js="../" * len(Path(source.folder).parts) + PLOTLY_JS_NAME)
                return _frame_summary(frame, report, folder=source.folder, info=source.info)
            except Exception as exc:  # one bad frame must not lose the sequence; reported below
                shutil.rmtree(staging / source.folder, ignore_errors=True)  # no half-written frame folder
                return {"name": source.name, "folder": None, "status": "failed",
                        "error": str(exc) if is_user_error(exc) else f"{type(exc).__name__}: {exc}",
                        **source.info}

        steps: list[Step] = [("decode", decode), *((stage.name, stage) for stage in pipeline)]
        overlap = config.overlap and usable_cpus() > 1  # one CPU: nothing to overlap on
        t0 = time.perf_counter()
        # writing is the longest step (PNG/PLY/HTML encoding): two frames at a time when overlapping;
        # closing() waits for the writes in flight before the stream (and the transaction) is left
        with FrameStream(sources, steps, overlap=overlap) as jobs, \
                closing(ordered_map(write, jobs, workers=2 if overlap else 1)) as written:
            # no bar off a terminal (None), none with -q (TQDM_DISABLE, read by tqdm only at its import)
            quiet = bool(os.environ.get("TQDM_DISABLE"))
            frames.extend(tqdm(written, total=total, desc="stereopipe", unit="frame", disable=True if quiet else None))
        total_s = time.perf_counter() - t0
        extra = run_info() if callable(run_info) else run_info
        summary = {
            "frames": frames,
            "processed": sum(f["status"] == "ok" for f in frames),
            "failed": sum(f["status"] != "ok" for f in frames),
            "total_s": total_s,
            "frames_per_second": len(frames) / total_s if total_s > 0 else None,
            "overlap": overlap,
            **(extra or {}),
        }
        if not frames:
            raise InputError("no frames to process")
        if summary["processed"] == 0:
            details = "; ".join(f"{f['name']}: {f['error']}" for f in frames[:3])
            raise InputError(f"every frame of the sequence failed ({details}{'; ...' if len(frames) > 3 else ''})")
        write_json(staging / "report.json", summary)
        from stereopipe.htmlreport import write_sequence_index
        write_sequence_index(summary, staging / "index.html")  # links each frame's report.html
    return summary


def is_user_error(exc: BaseException) -> bool:
    """True for the project's own error types and OSErrors (a user can cause them)."""
    from calib.errors import CalibrationError, FileReadError
    from stereopipe.errors import StereopipeError

    if isinstance(exc, (StereopipeError, CalibrationError, FileReadError, OSError)):
        return True
    cfp = sys.modules.get("cfpnet.errors")
    return cfp is not None and isinstance(exc, cfp.CFPNetError)
