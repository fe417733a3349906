"""``stereopipe batch MANIFEST.csv -o OUT``: every pair of a manifest, here or on a Ray cluster, resumable.

The batch package (numpy, OpenCV) and Ray are imported inside the command, so ``--help`` loads neither.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from stereopipe.cli import console
from stereopipe.cli.params import OutputFolder
from stereopipe.cli.process import EXIT_SOME_FRAMES_FAILED, apply_flags, process
from stereopipe.config import ProcessConfig, load_config

#: options of ``stereopipe process`` that mean the same here (shared, not redefined): what each row runs
SHARED_OPTIONS = ("method", "mesh", "device", "weights", "fusion_weights", "fusion_refine", "dtype", "subpixel",
                  "max_disparity",
                  "depth_range",
                  "rescale_calibration",
                  "calib_units", "square_size", "fusion", "ascii_ply", "max_pixels", "mesh_method", "cloud_format",
                  "mesh_format", "as_json", "quiet", "verbose")


@click.command("batch")
@click.argument("manifest", metavar="MANIFEST.csv", type=click.Path(path_type=Path))
@click.option("-o", "--out", "out_dir", type=OutputFolder(), required=True,
              help="Output folder: OUT/<name>/ per row (as `process` writes one pair), OUT/report.json.")
@click.option("--engine", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="local: the rows one after another in this process; ray: spread over Ray actors "
                   "(pip install 'stereopipe[ray]').")
@click.option("--address", default=None, metavar="ADDR",
              help="Ray cluster to use (what `ray start --head` prints, or 'auto') [default: RAY_ADDRESS, "
                   "else a Ray started on this machine for the run].")
@click.option("--workers", type=click.IntRange(min=1), default=None, metavar="N",
              help="Ray actors, each with its own pipeline [default: one per CPU of the cluster, one per GPU "
                   "with --device cuda].")
@click.option("--redo", is_flag=True, help="Process every row again, also those whose outputs are complete and "
              "up to date.")
@click.option("--config", "config_path", type=click.Path(path_type=Path), default=None,
              help="YAML configuration (see stereopipe.config); the options given here override its fields.")
def batch(manifest: Path, out_dir: Path, engine: str, address: str | None, workers: int | None, redo: bool,
          config_path: Path | None, **flags: Any) -> None:
    """Process every pair of MANIFEST.csv into OUT/<name>/, resumably, locally or on a Ray cluster.

    MANIFEST.csv has a header line 'calib,left,right[,name]' and one pair per row; paths may be relative to
    the manifest's folder; name (default: the left image's stem) is the row's output folder. A re-run skips
    the rows whose outputs are complete and were made from the same input files and options, so an
    interrupted batch resumes. Exit status 3 when some rows failed (the others are written, OUT/report.json
    lists why).
    """
    from stereopipe.batch import run_batch

    as_json = bool(flags.pop("as_json", False))
    if engine == "local" and address is not None:
        raise click.UsageError("--address needs --engine ray")
    if engine == "local" and workers not in (None, 1):
        raise click.UsageError("--workers needs --engine ray (the local engine runs the rows one after another; "
                               "--engine ray without --address spreads them over this machine's CPUs)")
    config = load_config(config_path) if config_path is not None else ProcessConfig()
    config = apply_flags(config, flags)
    bar = console.ProgressCallback("stereopipe batch", "row")
    try:
        summary = run_batch(manifest, out_dir, config, engine=engine, address=address, workers=workers,
                            redo=redo, progress=bar)
    finally:
        bar.close()
    report_batch(summary, out_dir, as_json)


def report_batch(summary: dict[str, Any], out_dir: Path, as_json: bool) -> None:
    """Tell the user what the batch did: warnings and failed rows on stderr, one line on stdout (or the JSON
    summary with ``--json``); exit status 3 when some rows failed."""
    rows = summary["rows"]
    for r in rows:
        for message in r.get("warnings") or []:
            console.warn(f"{r['name']}: {message}")
    failed = [r for r in rows if r["status"] == "failed"]
    if as_json:
        console.emit_json({**summary, "out_dir": str(out_dir)})
    else:
        rate = summary.get("rows_per_second")
        console.say(f"{summary['processed']}/{summary['total']} rows processed, {summary['skipped']} skipped "
                    f"(complete), {summary['failed']} failed" + (f" ({rate:.2f} rows/s)" if rate else "")
                    + f" -> {out_dir}")
    for r in failed:
        click.echo(f"stereopipe: failed {r['name']} (line {r['line']}): {r['error']}", err=True)
    if failed:
        raise click.exceptions.Exit(EXIT_SOME_FRAMES_FAILED)


batch.params.extend(p for p in process.params if p.name in SHARED_OPTIONS)
