"""The click group; each sub-command lives in its own module and is registered here.

The command modules import their heavy dependencies (torch, Open3D, OpenCV) inside the command bodies,
so ``stereopipe --help`` and ``stereopipe info`` load none of them.
"""

from __future__ import annotations

import click

from stereopipe.cli.batch import batch
from stereopipe.cli.calibrate import calibrate
from stereopipe.cli.console import verbosity_options
from stereopipe.cli.eval import eval_cmd
from stereopipe.cli.export_onnx import export_onnx
from stereopipe.cli.info import info
from stereopipe.cli.process import process
from stereopipe.cli.process_bag import process_bag
from stereopipe.cli.train import train


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="stereopipe")
@verbosity_options
def cli() -> None:
    """Stereo vision: calibration + image pair -> rectified images, disparity, depth, point cloud, mesh."""


for _command in (process, process_bag, batch, calibrate, info, eval_cmd, train):
    cli.add_command(_command)
cli.add_command(export_onnx)
