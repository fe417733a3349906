"""``stereopipe calibrate LEFT RIGHT``: stereo calibration from chessboard image pairs."""

from __future__ import annotations

from pathlib import Path

import click

from stereopipe.cli import console
from stereopipe.cli.console import verbosity_options


def parse_pattern(text: str) -> tuple[int, int]:
    """ "9x6" -> (9, 6) inner corners (columns x rows)."""
    parts = text.lower().replace("*", "x").split("x")
    try:
        cols, rows = (int(p) for p in parts)
    except ValueError:
        raise click.BadParameter(f"expected COLSxROWS inner corners such as 9x6, got {text!r}") from None
    if cols < 2 or rows < 2:
        raise click.BadParameter(f"a chessboard needs at least 2x2 inner corners, got {text!r}")
    return cols, rows


@click.command()
@click.argument("left", metavar="LEFT_GLOB_OR_DIR")
@click.argument("right", metavar="[RIGHT_GLOB_OR_DIR]", required=False)
@click.option(
    "--pattern", default="9x6", show_default=True, help="Inner corners of the chessboard, COLSxROWS."
)
@click.option(
    "--square",
    "square",
    type=float,
    default=None,
    help="Side of one square, in --units (default: 1, translations in squares).",
)
@click.option(
    "--units",
    type=click.Choice(["m", "cm", "mm", "in", "squares"]),
    default=None,
    help="Unit of --square; the calibration file stores metres. Required with --square.",
)
@click.option(
    "-o",
    "--out",
    "out_path",
    type=click.Path(path_type=Path, dir_okay=False),
    default=Path("calib.yaml"),
    show_default=True,
    help="Calibration file to write.",
)
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["stereopipe", "opencv"]),
    default=None,
    help="Output format (default: opencv for .xml/.yml, else stereopipe YAML).",
)
@click.option("--rational", is_flag=True, help="Use OpenCV's 8-coefficient rational distortion model.")
@click.option("--fix-intrinsic", is_flag=True, help="Keep each camera's own intrinsics; estimate only R, T.")
@click.option("--json", "as_json", is_flag=True,
              help="Print a JSON summary on stdout (pairs used and skipped, RMS, baseline, K1 K2 R T, output).")
@verbosity_options
def calibrate(
    left: str,
    right: str | None,
    pattern: str,
    square: float | None,
    units: str | None,
    out_path: Path,
    fmt: str | None,
    rational: bool,
    fix_intrinsic: bool,
    as_json: bool,
) -> None:
    """Calibrate a stereo rig from chessboard pairs and write CALIB (-o).

    LEFT and RIGHT are two directories, two globs (quote them) or one directory holding both sides
    (names containing "left" / "right", given once or twice); images pair up in sorted order. Prints
    the RMS reprojection error and the baseline.
    """
    from calib.chessboard import calibrate_stereo_chessboard
    from calib.io import save_calibration
    from calib.summary import rectified_geometry, rotation_angle_deg
    from stereopipe.cli.info import camera_order
    from stereopipe.errors import InputError
    from stereopipe.export.atomic import atomic_path
    from stereopipe.images import expand_sequence

    cols, rows = parse_pattern(pattern)
    if square is not None and units is None:
        raise click.BadParameter("give the unit of --square with --units (m, mm, ...)", param_hint="--units")
    if square is None:
        if units not in (None, "squares"):
            raise click.BadParameter(
                f"--units {units} needs --square (the side of one square)", param_hint="--square"
            )
        square, units = 1.0, "squares"
    if not square > 0:
        raise click.BadParameter(f"must be > 0, got {square}", param_hint="--square")
    assert units is not None

    if right is None:
        if not Path(left).is_dir():
            raise click.UsageError("give RIGHT_GLOB_OR_DIR too (LEFT alone must be a folder holding both sides)")
        right = left
    same_dir = Path(left).is_dir() and Path(left).resolve() == Path(right).resolve()
    lefts = expand_sequence(left, "left" if same_dir else None)
    rights = expand_sequence(right, "right" if same_dir else None)
    if len(lefts) != len(rights):
        raise InputError(f"LEFT names {len(lefts)} image(s) but RIGHT names {len(rights)}; they must pair up")
    if fmt is None:
        fmt = "opencv" if out_path.suffix.lower() in (".xml", ".yml") else "stereopipe"

    bar = console.ProgressCallback("chessboard", "pair")
    try:
        res = calibrate_stereo_chessboard(
            lefts,
            rights,
            pattern_size=(cols, rows),
            square_size=square,
            units=units,
            rational_model=rational,
            fix_intrinsic=fix_intrinsic,
            progress=bar,
        )
    finally:
        bar.close()
    calib = res.calibration
    with atomic_path(out_path) as tmp:
        save_calibration(calib, tmp, fmt=fmt)
    geometry = rectified_geometry(calib)
    if as_json:
        console.emit_json({
            "pairs": len(lefts), "used": [list(map(str, p)) for p in res.used_pairs],
            "skipped": [{"left": str(lp), "right": str(rp), "why": why} for lp, rp, why in res.skipped_pairs],
            "rms_stereo_px": res.rms_stereo, "rms_left_px": res.rms_left, "rms_right_px": res.rms_right,
            "image_size": list(res.image_size), "units": "squares" if units == "squares" else "m",
            "baseline": calib.baseline, "K1": calib.K1, "D1": calib.D1, "K2": calib.K2, "D2": calib.D2,
            "R": calib.R, "T": calib.T, "first_camera": geometry["first_camera"],
            "rotation_deg": rotation_angle_deg(calib.R), "output": str(out_path), "format": fmt,
        })
        if res.rms_stereo > 1.0:
            console.warn("RMS above 1 px; check the pattern size, blurred images or a moving board")
        return
    console.say(
        f"pairs: {len(res.used_pairs)} of {len(lefts)} used (chessboard {cols}x{rows} inner corners, "
        f"images {res.image_size[0]}x{res.image_size[1]})"
    )
    for lp, rp, why in res.skipped_pairs:
        console.say(f"  skipped {Path(lp).name} / {Path(rp).name}: {why}")
    console.say(
        f"RMS reprojection error: {res.rms_stereo:.3f} px stereo "
        f"(left camera {res.rms_left:.3f} px, right camera {res.rms_right:.3f} px)"
    )
    if res.rms_stereo > 1.0:
        console.warn("RMS above 1 px; check the pattern size, blurred images or a moving board")
    t = ", ".join(f"{v:.6g}" for v in calib.T)
    if units == "squares":
        console.say(
            f"baseline: {calib.baseline:.4f} squares (T = [{t}]); no metric scale: "
            "pass --square and --units for metres"
        )
    else:
        console.say(f"baseline: {calib.baseline:.6g} m (T = [{t}] m)")
    console.say(camera_order(geometry["first_camera"]))
    angle = rotation_angle_deg(calib.R)
    console.say(
        f"rotation between the cameras: {angle:.3f} deg; focal lengths {calib.K1[0, 0]:.2f} / "
        f"{calib.K2[0, 0]:.2f} px"
    )
    console.say(f"wrote {out_path} ({fmt} format)")
