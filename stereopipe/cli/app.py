"""The click group; each sub-command lives in its own module and is registered here."""

from __future__ import annotations

import importlib

import click


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="stereopipe")
def cli() -> None:
    """Stereo vision: calibration + image pair -> rectified images, disparity, depth, point cloud, mesh."""


# (module, command attribute). Modules import their heavy dependencies inside the command body.
_COMMANDS = [
    ("stereopipe.cli.process", "process"),
    ("stereopipe.cli.calibrate", "calibrate"),
    ("stereopipe.cli.info", "info"),
    ("stereopipe.cli.eval", "eval_cmd"),
    ("stereopipe.cli.train", "train"),
]

for _module, _attr in _COMMANDS:
    try:
        _mod = importlib.import_module(_module)
    except ModuleNotFoundError as _exc:  # a command not written yet during development
        if _exc.name != _module:
            raise
        continue
    cli.add_command(getattr(_mod, _attr))
