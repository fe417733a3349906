"""``stereopipe info CALIB``: what a user needs to sanity-check a stereo rig."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click


def parse_size(text: str | None) -> tuple[int, int] | None:
    """ "640x480" -> (640, 480)."""
    if text is None:
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected WIDTHxHEIGHT such as 640x480, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise click.BadParameter(f"width and height must be positive, got {text!r}")
    return w, h


def _fmt_length(v: float, units: str) -> str:
    if v == float("inf"):
        return "inf"
    return f"{v:.4g} squares" if units == "squares" else f"{v:.4g} m"


def camera_order(first_camera: str) -> str:
    """One line saying which camera is on which side (``first_camera`` of :func:`calib.summary.rig_summary`)."""
    other = {"left": "right", "right": "left", "top": "bottom", "bottom": "top"}[first_camera]
    line = f"camera order: camera 1 (LEFT images) on the {first_camera}, camera 2 (RIGHT images) on the {other}"
    if first_camera in ("right", "bottom"):
        line += ("; `process` matches such a pair mirrored and keeps every output in camera 1's frame "
                 "(if the cameras were named the other way round, swap the images)")
    return line


def format_summary(s: dict[str, Any]) -> str:
    """The summary of :func:`calib.summary.rig_summary` as readable text."""
    u = s["units"]
    lines = [
        f"calibration:  {s['source']}",
        f"image size:   {s['image_size'][0]} x {s['image_size'][1]} px",
        f"units:        source {s['source_units']}"
        + ("" if s["metric"] else "  (no metric scale: lengths below are in chessboard squares)"),
    ]
    r = s["rectified"]
    for side, n, where in (("left", 1, r["first_camera"]), ("right", 2, r["second_camera"])):
        c = s[side]
        dist = ", ".join(f"{v:.4g}" for v in c["distortion"]) or "-"
        lines.append(
            f"{f'camera {n}:':14s}({side.upper()} images, on the {where})  "
            f"fx {c['fx']:.3f}  fy {c['fy']:.3f} px, principal point "
            f"({c['cx']:.2f}, {c['cy']:.2f}) px"
        )
        lines.append(f"{'':14s}distortion [{c['distortion_model']}]: {dist}")
    t = ", ".join(f"{v:.5g}" for v in s["T"])
    lines.append(f"baseline:     {_fmt_length(s['baseline'], u)}  (T = [{t}])")
    lines.append(
        f"rotation:     {s['rotation_deg']:.3f} deg between the cameras"
        + ("  (already rectified)" if s["is_rectified"] else "")
    )
    lines.append(camera_order(r["first_camera"]))
    lines.append(
        f"rectified:    focal {r['focal_px']:.3f} px, principal point ({r['cx']:.2f}, {r['cy']:.2f}) px, "
        f"doffs {r['doffs_px']:.3f} px{'  (vertical rig)' if r['vertical'] else ''}"
    )
    lines.append(f"{'':14s}field of view {r['hfov_deg']:.2f} x {r['vfov_deg']:.2f} deg  [{r['method']}]")
    if s["ndisp"] is not None:
        note = "" if s["ndisp_sane"] is not None else "  (implausible: ignored)"
        lines.append(f"ndisp:        {s['ndisp']}{note}")
    d = s.get("depth_range")
    if d is not None:
        src = "from ndisp" if s.get("depth_range_from") == "ndisp" else "for the given range"
        lines.append(
            f"depth range:  {_fmt_length(d['z_min'], u)} .. {_fmt_length(d['z_max'], u)} for disparities "
            f"{d['d_min']:g} .. {d['d_max']:g} px ({src}); depth step at nearest "
            f"{_fmt_length(d['dz_per_px_at_z_min'], u)} per px"
        )
    return "\n".join(lines)


@click.command()
@click.argument("calib_path", metavar="CALIB", type=click.Path(path_type=Path))
@click.option(
    "--image-size",
    default=None,
    metavar="WxH",
    help="Image size, for formats that do not store it (OpenCV stereo_calib, KITTI per-frame).",
)
@click.option(
    "--disparity-range",
    type=(float, float),
    default=None,
    metavar="DMIN DMAX",
    help="Disparity range in pixels to report the depth range for (default: 1..ndisp if known).",
)
@click.option(
    "--units",
    type=click.Choice(["m", "cm", "mm", "in", "squares"]),
    default=None,
    help="Unit of the translations in files that do not say (OpenCV).",
)
@click.option(
    "--square-size",
    type=float,
    default=None,
    help="For OpenCV board calibrations in squares: the square side in --units.",
)
@click.option("--cameras", default=None, help="KITTI camera pair: 02/03 (default) or 00/01.")
@click.option("--kitti-raw", is_flag=True, help="KITTI calib_cam_to_cam.txt: the unrectified cameras.")
@click.option(
    "--alpha",
    type=click.FloatRange(-1.0, 1.0),
    default=0.0,
    show_default=True,
    help="Rectification free scaling, as process's rectify.alpha (0: only valid pixels, 1: all, -1: OpenCV's).",
)
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON (infinities as null).")
def info(
    calib_path: Path,
    image_size: str | None,
    disparity_range: tuple[float, float] | None,
    units: str | None,
    square_size: float | None,
    cameras: str | None,
    kitti_raw: bool,
    alpha: float,
    as_json: bool,
) -> None:
    """Summarise the stereo calibration CALIB: focal lengths, baseline in metres, principal points,
    rectified fields of view (the rectification ``process`` computes) and the depth range for a
    disparity range."""
    from calib.io import load_calibration
    from calib.summary import rig_summary
    from stereopipe.jsonsafe import to_json

    if disparity_range is not None and not disparity_range[0] < disparity_range[1]:
        raise click.BadParameter(
            f"expected DMIN < DMAX, got {disparity_range[0]:g} {disparity_range[1]:g}",
            param_hint="--disparity-range",
        )
    if not (alpha == -1.0 or 0.0 <= alpha <= 1.0):
        raise click.BadParameter(f"expected -1 or a value in [0, 1], got {alpha:g}", param_hint="--alpha")
    size = parse_size(image_size)
    calib = load_calibration(
        calib_path,
        size,
        units=units,
        square_size=square_size,
        cameras=cameras,
        kitti_raw=kitti_raw,
    )
    if size is not None and tuple(size) != tuple(calib.image_size):
        from stereopipe.cli.console import warn

        warn(f"--image-size {size[0]}x{size[1]} not used: {calib_path} gives the image size itself "
             f"({calib.image_size[0]}x{calib.image_size[1]})")
    summary = rig_summary(calib, disparity_range, alpha)
    if as_json:
        click.echo(to_json(summary), nl=False)
    else:
        click.echo(format_summary(summary))
