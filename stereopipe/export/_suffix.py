"""Choosing a writer from a file's extension."""

from __future__ import annotations

import os
from pathlib import Path

from stereopipe.errors import ConfigError


def suffix_of(path: str | os.PathLike, supported: tuple[str, ...], what: str) -> str:
    """The lower-case suffix of ``path`` if it is one of ``supported``, else a clear :class:`ConfigError`."""
    suffix = Path(path).suffix.lower()
    if suffix not in supported:
        shown = f"'{suffix}'" if suffix else "no extension"
        raise ConfigError(f"{path}: cannot write {what} with {shown} (supported: {', '.join(supported)})")
    return suffix
