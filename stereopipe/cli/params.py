"""Click parameter types shared by the sub-commands."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click


class OutputFolder(click.Path):
    """``-o OUT``: a path, but never the empty string (which would write into the current folder)."""

    def __init__(self) -> None:
        super().__init__(path_type=Path)

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, (str, bytes)) and not value:
            self.fail("the output folder is an empty path (give a folder, e.g. -o out)", param, ctx)
        return super().convert(value, param, ctx)
