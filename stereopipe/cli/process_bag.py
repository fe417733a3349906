"""``stereopipe process-bag``: the whole job for every synchronised frame of a ROS bag or a stereo video.

rosbags, OpenCV's video reader, torch and Open3D are imported inside the command, so ``--help`` loads none.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from stereopipe.cli import console
from stereopipe.cli.params import OutputFolder
from stereopipe.cli.process import EXIT_SOME_FRAMES_FAILED, apply_flags, process
from stereopipe.config import ProcessConfig, load_config

#: options of ``stereopipe process`` that mean the same here (shared, not redefined)
SHARED_OPTIONS = ("method", "mesh", "device", "weights", "fusion_weights", "fusion_refine", "dtype", "subpixel",
                  "max_disparity",
                  "depth_range",
                  "rescale_calibration",
                  "calib_units", "square_size", "fusion", "ascii_ply", "max_pixels", "mesh_method", "cloud_format",
                  "mesh_format", "overlap", "as_json", "quiet", "verbose")


@click.command("process-bag")
@click.argument("bag", metavar="[BAG]", required=False, type=click.Path(path_type=Path))
@click.option("--left-topic", metavar="TOPIC", help="Left image topic (sensor_msgs/Image or CompressedImage).")
@click.option("--right-topic", metavar="TOPIC", help="Right image topic.")
@click.option("-o", "--out", "out_dir", type=OutputFolder(), default=Path("out"), show_default=True,
              help="Output folder: one sub-folder per synchronised frame, plus report.json.")
@click.option("--calib", "calib_path", type=click.Path(path_type=Path), default=None,
              help="Calibration file or folder (any format of `stereopipe process`). Default for a bag: the "
                   "first message of each camera_info topic. Required for video.")
@click.option("--left-info", metavar="TOPIC", default=None,
              help="Left camera_info topic [default: <namespace of --left-topic>/camera_info].")
@click.option("--right-info", metavar="TOPIC", default=None,
              help="Right camera_info topic [default: <namespace of --right-topic>/camera_info].")
@click.option("--sync-tolerance", type=click.FloatRange(min=0), default=0.005, show_default=True, metavar="SECONDS",
              help="Most a left and a right stamp may differ by to make a frame (nearest neighbour).")
@click.option("--stamps", type=click.Choice(["header", "bag"]), default="header", show_default=True,
              help="Synchronise by the messages' header stamps or by the bag's recording times.")
@click.option("--start", type=float, default=None, metavar="SECONDS",
              help="Only frames from this many seconds after the bag's (video's) start.")
@click.option("--end", type=float, default=None, metavar="SECONDS", help="Only frames before this time.")
@click.option("--every", type=click.IntRange(min=1), default=1, show_default=True, metavar="N",
              help="Process every N-th synchronised frame.")
@click.option("--sbs", "sbs_video", type=click.Path(path_type=Path), default=None, metavar="VIDEO",
              help="A side-by-side stereo video instead of a bag (OpenCV VideoCapture).")
@click.option("--sbs-layout", type=click.Choice(["lr", "rl", "tb"]), default="lr", show_default=True,
              help="--sbs layout: left|right halves, right|left, or top (left) / bottom (right).")
@click.option("--left-video", type=click.Path(path_type=Path), default=None, metavar="VIDEO",
              help="Left video instead of a bag (frames paired by index with --right-video).")
@click.option("--right-video", type=click.Path(path_type=Path), default=None, metavar="VIDEO",
              help="Right video.")
@click.option("--config", "config_path", type=click.Path(path_type=Path), default=None,
              help="YAML configuration (see stereopipe.config); the options given here override its fields.")
def process_bag(bag: Path | None, left_topic: str | None, right_topic: str | None, out_dir: Path,
                calib_path: Path | None, left_info: str | None, right_info: str | None, sync_tolerance: float,
                stamps: str, start: float | None, end: float | None, every: int, sbs_video: Path | None,
                sbs_layout: str, left_video: Path | None, right_video: Path | None, config_path: Path | None,
                **flags: Any) -> None:
    """Process every synchronised stereo frame of a ROS bag (or a stereo video) into OUT/<frame>/.

    BAG is a ROS 1 .bag file or a ROS 2 bag (folder with metadata.yaml, sqlite3 or MCAP; or its .db3/.mcap
    file), read with the `rosbags` library (pip install 'stereopipe[ros]'). Left and right images are paired
    by header stamp within --sync-tolerance; frames are named <index>_<sec>.<nsec> after the left stamp.
    Without --calib the rig comes from the camera_info topics. Instead of a bag: --sbs VIDEO, or
    --left-video A --right-video B, with --calib. Exit status 3 when some frames failed (the others are
    written, report.json lists why).
    """
    from stereopipe.run import process_sources

    as_json = bool(flags.pop("as_json", False))

    videos = sbs_video is not None or left_video is not None or right_video is not None
    if bag is not None and videos:
        raise click.UsageError("give a BAG or a video (--sbs, --left-video/--right-video), not both")
    if bag is None and not videos:
        raise click.UsageError("give a BAG (with --left-topic and --right-topic), --sbs VIDEO, or "
                               "--left-video A --right-video B")
    config = load_config(config_path) if config_path is not None else ProcessConfig()
    config = apply_flags(config, flags)

    def load(image_size: tuple[int, int] | None) -> Any:
        from calib.io import load_calibration

        return load_calibration(calib_path, image_size=image_size, units=config.calib_units,  # type: ignore[arg-type]
                                square_size=config.square_size)

    if bag is not None:
        from stereopipe.sources.bag import BagFrames, BagSelection

        if not left_topic or not right_topic:
            raise click.UsageError("a bag needs --left-topic and --right-topic")
        selection = BagSelection(left_topic, right_topic, left_info=left_info, right_info=right_info,
                                 sync_tolerance=sync_tolerance, start=start, end=end, every=every, stamps=stamps,
                                 max_pixels=config.max_pixels)
        with BagFrames(bag, selection) as frames:
            bag_frames = frames

            def calibration() -> Any:
                return load(bag_frames.image_size()) if calib_path is not None else bag_frames.calibration()

            def run_info() -> dict[str, Any]:
                info = bag_frames.report()
                if calib_path is not None:
                    info["calibration"] = str(calib_path)
                return info

            summary = process_sources(calibration, frames, out_dir, config, run_info=run_info)
    else:
        from stereopipe.sources.video import VideoFrames, VideoSelection

        if calib_path is None:
            raise click.UsageError("video input needs --calib CALIB")
        if sbs_video is None and (left_video is None or right_video is None):
            raise click.UsageError("two videos need both --left-video and --right-video")
        if sbs_video is not None and (left_video is not None or right_video is not None):
            raise click.UsageError("give --sbs VIDEO or --left-video/--right-video, not both")
        with VideoFrames(sbs=sbs_video, left=left_video, right=right_video, layout=sbs_layout,
                         selection=VideoSelection(start=start, end=end, every=every,
                                                  max_pixels=config.max_pixels)) as frames:
            video_frames = frames

            def video_calibration() -> Any:
                return load(video_frames.image_size())

            def video_info() -> dict[str, Any]:
                return {**video_frames.report(), "calibration": str(calib_path)}

            summary = process_sources(video_calibration, frames, out_dir, config, total=frames.expected_count,
                                      run_info=video_info)
    _echo(summary, out_dir, as_json)


def _echo(summary: dict[str, Any], out_dir: Path, as_json: bool = False) -> None:
    """The run in a few lines (or the JSON summary with --json): warnings and skipped frames on stderr, the
    count on stdout; exit 3 if some frames failed."""
    frames = summary["frames"]
    for message in summary.get("warnings", []):
        console.warn(message)
    for f in frames:
        for message in f.get("warnings", []):
            console.warn(f"{f['name']}: {message}")
    failed = [f for f in frames if f["status"] != "ok"]
    if as_json:
        console.emit_json({**summary, "out_dir": str(out_dir)})
    line = f"{len(frames) - len(failed)}/{len(frames)} frames processed"
    if "synchronised" in summary:
        unmatched = summary["unmatched"]
        line += (f" ({summary['synchronised']} synchronised; unmatched: {unmatched['left']} left, "
                 f"{unmatched['right']} right; {summary['unreadable']} unreadable messages)")
    if not as_json:
        console.say(f"{line} -> {out_dir}")
    for f in failed:
        click.echo(f"stereopipe: skipped {f['name']}: {f['error']}", err=True)
    if failed:
        raise click.exceptions.Exit(EXIT_SOME_FRAMES_FAILED)


process_bag.params.extend(p for p in process.params if p.name in SHARED_OPTIONS)
