"""``stereopipe process CALIB LEFT RIGHT``: the whole job, for one pair or a sequence."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import click

from stereopipe.cli import console
from stereopipe.cli.console import verbosity_options
from stereopipe.cli.params import OutputFolder
from stereopipe.config import CFPNET_SUBPIXEL, FUSION_REFINE, MeshConfig, ProcessConfig, load_config
from stereopipe.errors import InputError


@click.command()
@click.argument("calib_path", metavar="CALIB", type=click.Path(path_type=Path))
@click.argument("left", metavar="LEFT")
@click.argument("right", metavar="RIGHT")
@click.option("-o", "--out", "out_dir", type=OutputFolder(), default=Path("out"), show_default=True,
              help="Output folder (one sub-folder per frame for sequences).")
@click.option("--method", type=click.Choice(["sgm", "cfpnet", "fusion", "auto", "compare"]), default=None,
              help="Disparity matcher [default: auto: the best of fusion, cfpnet and sgm by their validation "
                   "records (MODEL_CARD.md); fusion: CFP-Net and SGM combined per pixel by a learned model].")
@click.option("--config", "config_path", type=click.Path(path_type=Path), default=None,
              help="YAML configuration (see stereopipe.config) instead of the default stages; the other "
                   "options given here override its fields.")
@click.option("--mesh", is_flag=True, help="Also reconstruct a mesh (mesh.ply).")
@click.option("--mesh-method", type=click.Choice(["grid", "poisson", "ball_pivoting"]), default=None,
              help="How the mesh is built (implies --mesh) [default: grid: the organised depth grid "
                   "triangulated, no triangle across a depth jump; poisson/ball_pivoting: Open3D].")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default=None, help="[default: cpu]")
@click.option("--weights", type=click.Path(path_type=Path), default=None, help="CFP-Net checkpoint (.safetensors).")
@click.option("--fusion-weights", type=click.Path(path_type=Path), default=None,
              help="Fusion model of --method fusion (.safetensors, python -m stereopipe.fusion.train) "
                   "[default: the shipped one].")
@click.option("--fusion-refine", type=click.Choice(FUSION_REFINE), default=None,
              help="Refinement of the fused disparity [default: wmf: a weighted median guided by the left "
                   "image (FUSION_CARD.md); wmf-confident: the same, but only the pixels the fusion is "
                   "confident of vote; none: the fusion model's output as is].")
@click.option("--dtype", type=click.Choice(["auto", "float32", "bfloat16", "float16"]), default=None,
              help="Precision of the network [default: auto: bfloat16 on CPUs with native bf16 (measured as "
                   "accurate, benchmarks/README.md), else float32].")
@click.option("--subpixel", type=click.Choice(CFPNET_SUBPIXEL), default=None,
              help="--method cfpnet: how the network's disparity is finished [default: as the weights say; "
                   "cost for the shipped ones: refined against the full-resolution matching cost "
                   "(MODEL_CARD.md); none: the network's regression as is]. The learned fusion always reads "
                   "the unrefined network.")
@click.option("--max-disparity", type=click.IntRange(min=1), default=None, help="Disparity search bound in pixels.")
@click.option("--depth-range", type=(float, float), default=None, metavar="ZMIN ZMAX",
              help="Depth range in metres; sets the disparity search range and drops points outside it.")
@click.option("--gt", "gt_path", type=click.Path(path_type=Path), default=None,
              help="Ground-truth disparity (PFM, KITTI PNG, npy) for metrics in the report (compare mode).")
@click.option("--gt-scale", type=float, default=None, help="Scale of an 8-bit Middlebury GT image (e.g. 4).")
@click.option("--rescale-calibration", is_flag=True,
              help="Scale the calibration's intrinsics to the images' size when they differ.")
@click.option("--calib-units", type=str, default=None,
              help="Length unit of an OpenCV calibration's T where the file does not say (m, mm, squares).")
@click.option("--square-size", type=float, default=None,
              help="Chessboard square side in --calib-units, for an OpenCV calibration made in squares.")
@click.option("--fusion/--no-fusion", default=None,
              help="--method cfpnet: the older confidence-threshold rule (SGM's disparity where the network is "
                   "unsure and SGM is confident). Default: on when the weights' validation record shows that "
                   "it helps (MODEL_CARD.md). The learned fusion is --method fusion.")
@click.option("--ascii", "ascii_ply", is_flag=True, help="Write PLY (and PCD) files as ASCII instead of binary.")
@click.option("--cloud-format", type=click.Choice(["ply", "pcd", "xyz"]), default=None,
              help="Point-cloud file cloud.FORMAT [default: ply, binary float32; pcd: PCL; xyz: text x y z].")
@click.option("--mesh-format", type=click.Choice(["ply", "obj", "glb"]), default=None,
              help="Mesh file mesh.FORMAT (implies --mesh) [default: ply; glb is glTF, y up: the camera "
                   "frame's y and z negated].")
@click.option("--max-pixels", type=click.IntRange(min=64), default=None,
              help="Refuse input images whose header declares more pixels than this, before decoding "
                   "[default: 100000000].")
@click.option("--overlap/--no-overlap", default=None,
              help="Overlap a sequence's frames: decoding and each stage in a thread of its own while two "
                   "threads write the frames before; the same outputs [default: on; config key 'overlap'].")
@click.option("--json", "as_json", is_flag=True,
              help="Print a JSON summary on stdout (every frame's status, method, fractions, depth, warnings).")
@verbosity_options
def process(calib_path: Path, left: str, right: str, out_dir: Path, config_path: Path | None, as_json: bool,
            **flags: Any) -> None:
    """Rectify LEFT/RIGHT with CALIB, compute disparity, depth, a point cloud [and a mesh], write to OUT.

    LEFT and RIGHT are two image files, two directories or two globs of the same length (a sequence).
    """
    from stereopipe.images import pair_sequences
    from stereopipe.run import process_pairs

    config = load_config(config_path) if config_path is not None else ProcessConfig()
    config = apply_flags(config, flags)
    pairs = pair_sequences(left, right)
    summary = process_pairs(calib_path, pairs, out_dir, config)
    report_summary(summary, out_dir, single=len(pairs) == 1, as_json=as_json)


def report_summary(summary: dict[str, Any], out_dir: Path, single: bool, as_json: bool) -> None:
    """Tell the user what a run did: warnings on stderr, one line per pair or sequence (or the JSON
    summary with ``--json``), skipped frames on stderr; exit status 3 when some frames failed."""
    frames = summary["frames"]
    for f in frames:
        prefix = "" if single else f"{f['name']}: "
        if f.get("reason"):
            console.detail(f"{prefix}matcher: {f['method']} ({f['reason']})")
        for message in f.get("warnings", []):
            console.warn(f"{prefix}{message}", key=message)
        for stage, seconds in (f.get("timings") or {}).items():
            console.detail(f"{prefix}{stage}: {seconds:.3f} s")
    failed = [f for f in frames if f["status"] != "ok"]
    if as_json:
        console.emit_json({**summary, "out_dir": str(out_dir)})
    elif single:
        frame = frames[0]
        console.say(
            f"{frame['method']}: {frame['valid_fraction'] * 100:.1f}% measured disparity"
            + (f" (+{frame['filled_fraction'] * 100:.1f}% filled)" if frame.get("filled_fraction") else "")
            + f", median depth {frame['median_depth_m']:.3f} m, {frame['cloud_points']} points -> {out_dir}"
        )
    else:
        fps = summary.get("frames_per_second")
        rate = f" ({fps:.2f} frames/s)" if isinstance(fps, (int, float)) else ""
        console.say(f"{len(frames) - len(failed)}/{len(frames)} frames processed{rate} -> {out_dir}")
    for f in failed:
        click.echo(f"stereopipe: skipped {f['name']}: {f['error']}", err=True)
    if failed:  # some frames failed, the others were written: a status of its own
        raise click.exceptions.Exit(EXIT_SOME_FRAMES_FAILED)


#: exit status when some frames of a sequence failed and the others were written
EXIT_SOME_FRAMES_FAILED = 3


#: flag -> the configuration fields it sets: "stage.field" in the pipeline (every stage of that type;
#: none there: ignored) or a field of ProcessConfig. ``--mesh`` adds a mesh stage when there is none.
FLAG_FIELDS: dict[str, tuple[str, ...]] = {
    "method": ("disparity.method",),
    "device": ("disparity.device", "rectify.device"),
    "weights": ("disparity.weights",),
    "fusion_weights": ("disparity.fusion_weights",),
    "fusion_refine": ("disparity.fusion_refine",),
    "dtype": ("disparity.dtype",),
    "subpixel": ("disparity.cfpnet.subpixel",),
    "max_disparity": ("disparity.max_disparity",),
    "depth_range": ("disparity.depth_range", "depth.z_range"),
    "fusion": ("disparity.fusion",),
    "mesh_method": ("mesh.method",),
    "gt_path": ("gt",),
    "gt_scale": ("gt_scale",),
    "rescale_calibration": ("rescale_calibration",),
    "calib_units": ("calib_units",),
    "square_size": ("square_size",),
    "ascii_ply": ("ascii_ply",),
    "cloud_format": ("cloud_format",),
    "mesh_format": ("mesh_format",),
    "max_pixels": ("max_pixels",),
    "overlap": ("overlap",),
}
#: on/off flags whose "off" means "not given" (the configuration decides)
SWITCHES = ("mesh", "rescale_calibration", "ascii_ply")


def apply_flags(config: ProcessConfig, flags: Mapping[str, Any]) -> ProcessConfig:
    """``config`` with the command-line flags that were given applied (None = not given): the one
    place where the options of ``stereopipe process`` meet the configuration."""
    depth_range = flags.get("depth_range")
    if depth_range is not None and not (0 < depth_range[0] < depth_range[1]):
        raise InputError(f"--depth-range: expected 0 < ZMIN < ZMAX, got {depth_range[0]} {depth_range[1]}")
    if flags.get("method") == "sgm" and flags.get("fusion") is not None:
        raise click.UsageError("--fusion/--no-fusion is a CFP-Net option (the network's older confidence rule); "
                               "--method sgm has no network to fuse")
    pipeline = config.pipeline
    process: dict[str, Any] = {}
    for flag, value in flags.items():
        if value is None or (value is False and flag in SWITCHES):
            continue
        if flag in ("mesh", "mesh_method", "mesh_format"):
            pipeline = pipeline.with_stage(MeshConfig())
            if flag == "mesh":
                continue
        for target in FLAG_FIELDS[flag]:
            stage, _, name = target.rpartition(".")
            if target == "rectify.device" and value == "cpu":
                value_here: Any = None  # the rectify stage's CPU path is its default (no torch device)
            else:
                value_here = str(value) if isinstance(value, Path) else value
            if "." in stage:  # a field of a stage's sub-configuration, e.g. disparity.cfpnet.subpixel
                stage, sub = stage.split(".", 1)
                pipeline = pipeline.override_part(stage, sub, **{name: value_here})
            elif stage:
                pipeline = pipeline.override(stage, **{name: value_here})
            else:
                process[name] = value_here
    return config.replace(pipeline=pipeline, **process)
