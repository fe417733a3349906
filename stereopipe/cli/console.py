"""How the CLI talks: one verbosity for every command, warnings on stderr, progress bars, JSON summaries.

``-q/--quiet`` keeps only errors (and the ``--json`` document); ``-v/--verbose`` adds details (per-stage
timings, the matcher's reasons). They work before the command (``stereopipe -q process ...``) and after it
(``stereopipe process ... -q``).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

import click

QUIET, NORMAL, VERBOSE = 0, 1, 2
_level = NORMAL
_shown: set[str] = set()  # warnings already on stderr in this invocation
_set_by_us: list[bool] = []  # TQDM_DISABLE was set by -q (and is unset again by the next set_level)
T = TypeVar("T")


def set_level(level: int) -> None:
    """Set the verbosity (:data:`QUIET`, :data:`NORMAL`, :data:`VERBOSE`)."""
    import os

    global _level
    _level = level
    _shown.clear()
    if not _bars():  # every tqdm bar, the library's too, honours this (tqdm >= 4.66)
        os.environ["TQDM_DISABLE"] = "1"
        _set_by_us.append(True)
    elif _set_by_us:
        os.environ.pop("TQDM_DISABLE", None)
        _set_by_us.clear()


def level() -> int:
    return _level


def _bars() -> bool:
    """Progress bars are drawn at normal verbosity on a terminal (not into a log or a pipe, where they
    would add lines to what should be one line per message)."""
    return _level >= NORMAL and sys.stderr.isatty()


def _apply(ctx: click.Context, param: click.Parameter, value: bool) -> bool:
    if value:
        other = "verbose" if param.name == "quiet" else "quiet"
        if ctx.meta.get(f"stereopipe.{other}"):
            raise click.UsageError("-q/--quiet and -v/--verbose contradict each other: give one")
        ctx.meta[f"stereopipe.{param.name}"] = True
        set_level(QUIET if param.name == "quiet" else VERBOSE)
    return value


def verbosity_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """``-q/--quiet`` and ``-v/--verbose`` on a command (eager, not passed to the function)."""
    f = click.option("-v", "--verbose", is_flag=True, expose_value=False, is_eager=True, callback=_apply,
                     help="Say more: per-stage timings, why a matcher was chosen.")(f)
    return click.option("-q", "--quiet", is_flag=True, expose_value=False, is_eager=True, callback=_apply,
                        help="Print only errors (and --json output); no progress bars or warnings.")(f)


def say(message: str) -> None:
    """A normal line on stdout (not with -q)."""
    if _level >= NORMAL:
        click.echo(message)


def detail(message: str) -> None:
    """A detail line on stderr (only with -v)."""
    if _level >= VERBOSE:
        click.echo(message, err=True)


def warn(message: str, key: str | None = None) -> None:
    """A warning: one line on stderr (not with -q), once per invocation for the same ``key`` (default:
    the message; a run's warnings reach here both as they happen and from its summary)."""
    key = message if key is None else key
    if _level >= NORMAL and key not in _shown:
        click.echo(f"stereopipe: warning: {message}", err=True)
    _shown.add(key)


def emit_json(document: Any) -> None:
    """A machine-readable summary on stdout (always, also with -q): strict JSON, NaN as null."""
    from stereopipe.jsonsafe import to_json

    sys.stdout.write(to_json(document))
    sys.stdout.flush()


def progress(items: Iterable[T], total: int | None = None, desc: str = "stereopipe", unit: str = "frame"
             ) -> Iterator[T]:
    """``items`` with a tqdm progress bar on stderr (none with -q or off a terminal)."""
    from tqdm import tqdm

    yield from tqdm(items, total=total, desc=desc, unit=unit, disable=not _bars(), file=sys.stderr)


class ProgressCallback:
    """``callback(done, total)`` drawing a progress bar on stderr (none with -q or off a terminal);
    ``close()`` at the end."""

    def __init__(self, desc: str, unit: str) -> None:
        self.desc, self.unit, self.bar = desc, unit, None

    def __call__(self, done: int, total: int) -> None:
        from tqdm import tqdm

        if self.bar is None:
            self.bar = tqdm(total=total, desc=self.desc, unit=self.unit, disable=not _bars(), file=sys.stderr)
        self.bar.n = done
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
