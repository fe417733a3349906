"""Running the pipeline over one pair or a sequence and writing the outputs (what the CLI calls)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from calib.model import StereoCalibration
from stereopipe.config import ProcessConfig
from stereopipe.errors import InputError
from stereopipe.frame import StereoFrame
from stereopipe.images import read_image
from stereopipe.pipeline import Pipeline


def load_frame(
    calibration: StereoCalibration, left_path: Path, right_path: Path, rescale: bool = False
) -> StereoFrame:
    """Read a pair and check it against the calibration.

    Raises:
        InputError: unreadable images, images of different sizes, or a size that does not match
            the calibration (unless ``rescale``, which applies ``StereoCalibration.scaled``).
    """
    left, right = read_image(left_path), read_image(right_path)
    if left.shape != right.shape:
        raise InputError(
            f"{left_path} is {left.shape[1]}x{left.shape[0]} but {right_path} is "
            f"{right.shape[1]}x{right.shape[0]}: a stereo pair needs images of the same size"
        )
    size = (left.shape[1], left.shape[0])
    if tuple(calibration.image_size) != size:
        if not rescale:
            cw, ch = calibration.image_size
            raise InputError(
                f"{left_path} is {size[0]}x{size[1]} but the calibration ({calibration.source or 'CALIB'}) is "
                f"for {cw}x{ch} images: pass --rescale-calibration to scale the intrinsics "
                f"(StereoCalibration.scaled) if the images were only resized"
            )
        calibration = calibration.scaled(size)
    frame = StereoFrame(left=left, right=right, calibration=calibration, name=Path(left_path).stem)
    if calibration.source_units == "squares":
        frame.warn(
            "the calibration has no metric scale (translations in chessboard squares): depth and points "
            "are in squares; pass --square-size (and --calib-units) to get metres"
        )
    return frame


def _frame_summary(frame: StereoFrame, report: dict[str, Any]) -> dict[str, Any]:
    depth = report.get("depth_stats_m") or {}
    return {
        "name": frame.name,
        "status": "ok",
        "method": report.get("method"),
        "valid_fraction": report.get("valid_fraction", 0.0),
        "median_depth_m": depth.get("median", float("nan")),
        "cloud_points": report.get("cloud_points", 0),
    }


def process_pairs(
    calib_path: Path, pairs: list[tuple[Path, Path]], out_dir: Path, config: ProcessConfig | None = None
) -> dict[str, Any]:
    """Process pairs with one pipeline built from ``config`` (rectification maps are computed once).

    A single pair writes into ``out_dir``; a sequence writes one sub-folder per frame (named after
    the left image) plus ``out_dir/report.json`` with each frame's status. In a sequence a failing
    frame is reported and skipped; a single pair's error propagates. With ``config.gt`` (single pair
    only) the report holds the disparity's metrics against that ground truth.
    """
    from calib.io import load_calibration
    from stereopipe.outputs import write_frame_outputs, write_json
    from stereopipe.report import frame_report

    config = config if config is not None else ProcessConfig()
    if config.gt is not None and len(pairs) > 1:
        raise InputError("--gt applies to a single pair, not a sequence")
    first = read_image(pairs[0][0])
    calibration = load_calibration(
        calib_path,
        image_size=(first.shape[1], first.shape[0]),
        units=config.calib_units,
        square_size=config.square_size,
    )
    pipeline = Pipeline.from_config(config.pipeline)
    gt = None
    if config.gt is not None:
        from cfpnet.data.disparity_io import read_disparity

        gt = read_disparity(config.gt, scale=config.gt_scale)

    if len(pairs) == 1:
        frame = load_frame(calibration, *pairs[0], rescale=config.rescale_calibration)
        frame = pipeline(frame)
        report = frame_report(frame, gt=gt)
        write_frame_outputs(frame, report, out_dir, ascii_ply=config.ascii_ply)
        return {"frames": [_frame_summary(frame, report)]}

    from tqdm import tqdm

    frames: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for left_path, right_path in tqdm(pairs, desc="stereopipe", unit="frame"):
        name = Path(left_path).stem
        try:
            frame = load_frame(calibration, left_path, right_path, rescale=config.rescale_calibration)
            frame = pipeline(frame)
            report = frame_report(frame)
            write_frame_outputs(frame, report, out_dir / name, ascii_ply=config.ascii_ply)
            frames.append(_frame_summary(frame, report))
        except Exception as exc:  # one bad frame must not lose the sequence; reported below
            frames.append({"name": name, "status": "failed", "error": f"{type(exc).__name__}: {exc}",
                           "left": str(left_path), "right": str(right_path)})
    summary = {
        "frames": frames,
        "processed": sum(f["status"] == "ok" for f in frames),
        "failed": sum(f["status"] != "ok" for f in frames),
        "total_s": time.perf_counter() - t0,
        "calibration": str(calib_path),
    }
    write_json(out_dir / "report.json", summary)
    return summary
