"""``stereopipe eval``: score a matcher on benchmark scenes whose layout is detected from their files."""

from __future__ import annotations

import time
from pathlib import Path

import click

from stereopipe.cli import console
from stereopipe.cli.console import verbosity_options
from stereopipe.cli.params import OutputFolder
from stereopipe.config import CFPNET_SUBPIXEL, DEFAULT_FUSION_REFINE, FUSION_REFINE


@click.command("eval")
@click.argument(
    "dataset_paths", metavar="DATASET_PATH...", nargs=-1, required=True, type=click.Path(path_type=Path)
)
@click.option(
    "--method",
    type=click.Choice(["sgm", "cfpnet", "fusion", "auto"]),
    default="auto",
    show_default=True,
    help="Matcher to evaluate (auto: the best of fusion, cfpnet and sgm by their validation records).",
)
@click.option("--weights", type=click.Path(path_type=Path), default=None, help="CFP-Net checkpoint.")
@click.option("--fusion-weights", type=click.Path(path_type=Path), default=None,
              help="Fusion model of --method fusion [default: the shipped one].")
@click.option("--fusion-refine", type=click.Choice(FUSION_REFINE), default=DEFAULT_FUSION_REFINE, show_default=True,
              help="Refinement of the fused disparity (wmf: image-guided weighted median; wmf-confident: "
                   "the same, only the confident pixels vote; none).")
@click.option(
    "-o",
    "--out",
    "out_dir",
    type=OutputFolder(),
    default=None,
    help="Output folder for metrics.csv, metrics.json and error_maps/ (default: eval_<method>).",
)
@click.option(
    "--max-disparity",
    type=click.IntRange(min=1),
    default=None,
    help="One search bound for every scene (default: per scene, from ndisp / KITTI 192 / GT range).",
)
@click.option(
    "--invalid-as-bad/--invalid-ignored",
    default=True,
    show_default=True,
    help="Whether pixels the matcher leaves without disparity count as bad.",
)
@click.option(
    "--error-maps/--no-error-maps", default=True, show_default=True, help="Write per-scene error maps."
)
@click.option("--fusion/--no-fusion", default=None,
              help="--method cfpnet: the older confidence-threshold rule (SGM where the network is unsure). "
                   "Default: on when the weights' validation record shows that it helps.")
@click.option("--device", type=click.Choice(["cpu", "cuda"]), default="cpu", show_default=True)
@click.option("--dtype", type=click.Choice(["auto", "float32", "bfloat16", "float16"]), default="auto",
              show_default=True, help="Precision of the network (auto: bfloat16 on CPUs with native bf16).")
@click.option("--subpixel", type=click.Choice(CFPNET_SUBPIXEL), default=None,
              help="--method cfpnet: the network's disparity refined against the full-resolution cost or not "
                   "[default: as the weights say; cost for the shipped ones].")
@click.option("--json", "as_json", is_flag=True,
              help="Print the metrics as JSON on stdout (means, per family, per scene, failures, outputs).")
@verbosity_options
def eval_cmd(
    dataset_paths: tuple[Path, ...],
    method: str,
    weights: Path | None,
    fusion_weights: Path | None,
    fusion_refine: str,
    out_dir: Path | None,
    max_disparity: int | None,
    invalid_as_bad: bool,
    error_maps: bool,
    fusion: bool | None,
    device: str,
    dtype: str,
    subpixel: str | None,
    as_json: bool,
) -> None:
    """Evaluate a matcher on DATASET_PATH... (scene folders, dataset roots or list files).

    Recognised layouts: SceneFlow, KITTI 2012/2015, Middlebury 2001/2003/2005-2006/2014, ETH3D
    two-view and list files of 'left right [disparity]' lines. Prints a table per scene and the
    means, and writes metrics.csv, metrics.json and error maps.
    """
    from cfpnet.data.detect import open_datasets
    from cfpnet.errors import CFPNetError
    from stereopipe.config import CFPNetParams, DisparityConfig
    from stereopipe.errors import StereopipeError
    from stereopipe.evaluate import evaluate, format_table, write_report
    from stereopipe.matchers.select import select_matcher
    from stereopipe.output_dir import OutputTransaction

    out = out_dir if out_dir is not None else Path(f"eval_{method}")
    t0 = time.perf_counter()
    try:
        # -o checked and locked before any work; the outputs appear together when the run succeeds
        with OutputTransaction(out) as staging:
            datasets, problems = open_datasets(list(dataset_paths))
            for p in problems:
                console.warn(f"skipped: {p}")
            n = sum(len(d) for d in datasets)
            matcher, reason = select_matcher(DisparityConfig(
                method=method, weights=str(weights) if weights else None, device=device, dtype=dtype,
                fusion_weights=str(fusion_weights) if fusion_weights else None, fusion_refine=fusion_refine,
                fusion=fusion, cfpnet=CFPNetParams(subpixel=subpixel)))
            console.detail(f"{n} scenes in {len(datasets)} dataset(s); matcher: {reason}")
            bar = console.ProgressCallback("eval", "scene")
            done = [0]

            def progress(row: dict) -> None:
                done[0] += 1
                bar(done[0], n)
                console.detail(f"  {row['family']}/{row['scene']}: {row['time_s']:.2f} s")

            report = evaluate(
                matcher,
                datasets,
                max_disparity=max_disparity,
                invalid_as_bad=invalid_as_bad,
                out_dir=staging,
                error_maps=error_maps,
                progress=progress,
                on_error="skip",
            )
            bar.close()
            for e in report.errors:
                click.echo(f"stereopipe: failed: {e}", err=True)
            if not report.rows:
                raise click.ClickException(f"no scene could be evaluated ({len(report.errors)} failed)")
            csv_path, json_path = (out / p.name for p in write_report(report, staging))
            from stereopipe.htmlreport import write_eval_report
            write_eval_report(report, staging / "report.html")
    except (StereopipeError, CFPNetError) as exc:
        raise click.ClickException(str(exc)) from exc
    if as_json:
        import json

        console.emit_json({"metrics": json.loads(json_path.read_text()), "errors": list(report.errors),
                           "csv": str(csv_path), "json": str(json_path), "seconds": time.perf_counter() - t0})
        return
    console.say(format_table(report))
    if report.errors:
        console.say(f"{len(report.errors)} scene(s) failed and are not in the means (see above)")
    console.say(
        f"wrote {csv_path}, {json_path}"
        + (f", {out / 'error_maps'}/" if error_maps else "")
        + f" in {time.perf_counter() - t0:.1f} s"
    )
