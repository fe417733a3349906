"""The click group; each sub-command lives in its own module, imported when the command runs (or when
``--help`` lists it), so ``stereopipe process`` loads no other command's module.

The command modules import their heavy dependencies (torch, Open3D, OpenCV) inside the command bodies,
so ``stereopipe --help`` and ``stereopipe info`` load none of them.
"""

from __future__ import annotations

import importlib

import click

from stereopipe.cli.console import verbosity_options

#: command name -> ``"module:attribute"`` of its click command
COMMANDS: dict[str, str] = {
    "process": "stereopipe.cli.process:process",
    "process-bag": "stereopipe.cli.process_bag:process_bag",
    "batch": "stereopipe.cli.batch:batch",
    "calibrate": "stereopipe.cli.calibrate:calibrate",
    "info": "stereopipe.cli.info:info",
    "eval": "stereopipe.cli.eval:eval_cmd",
    "train": "stereopipe.cli.train:train",
    "export-onnx": "stereopipe.cli.export_onnx:export_onnx",
}


class LazyGroup(click.Group):
    """A group whose sub-commands (:data:`COMMANDS`) are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*super().list_commands(ctx), *COMMANDS})

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in self.commands and name in COMMANDS:
            module, _, attr = COMMANDS[name].partition(":")
            self.add_command(getattr(importlib.import_module(module), attr), name)
        return super().get_command(ctx, name)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="stereopipe")
@verbosity_options
def cli() -> None:
    """Stereo vision: calibration + image pair -> rectified images, disparity, depth, point cloud, mesh."""
