"""The ``stereopipe`` command: a thin shell over the library's stages.

Every user-caused error (project exception types, missing files) becomes one line on stderr and
exit status 1; usage errors exit with 2 (click's convention).
"""

from __future__ import annotations

import sys

import click

from stereopipe.cli.app import cli

#: The project's exception types whose message is shown to the user as one line: (module, class).
_USER_ERRORS = (
    ("stereopipe.errors", "StereopipeError"),
    ("calib.errors", "CalibrationError"),
    ("cfpnet.errors", "CFPNetError"),
    ("calib.errors", "FileReadError"),
)


def is_user_error(exc: BaseException) -> bool:
    """True for errors a user can cause (the project's error types, missing or unreadable files).

    A project error type is looked up only if its module is loaded (an exception of it cannot exist
    otherwise), so reporting a calibration error does not import cfpnet and torch.
    """
    if isinstance(exc, OSError):  # disk full, permission, a folder where a file goes, ...
        return True
    for module, name in _USER_ERRORS:
        loaded = sys.modules.get(module)
        if loaded is not None and isinstance(exc, getattr(loaded, name)):
            return True
    return False


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
    """Warnings reach the user as one plain line, once (they are also recorded in report.json)."""
    from stereopipe.cli import console

    console.warn(str(message))


def _terminated(signum: int, frame) -> None:  # noqa: ANN001
    """SIGTERM: unwind like Ctrl-C, so that staged outputs are removed and nothing half-written remains."""
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``stereopipe`` console script.

    Exit statuses: 0 success; 1 an error (one line on stderr, nothing written); 2 a usage error; 3 some
    frames of a sequence failed (the others were written); 130 interrupted (Ctrl-C); 143 terminated.
    """
    import signal
    import warnings

    for stream in (sys.stdout, sys.stderr):  # file names that are not UTF-8 are shown escaped, never raised on
        if hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")
    signal.signal(signal.SIGTERM, _terminated)
    warnings.showwarning = _show_warning
    from stereopipe.cli import console

    console.set_level(console.NORMAL)  # -q / -v set it again for this invocation
    try:
        code = cli.main(args=argv, prog_name="stereopipe", standalone_mode=False)
        if isinstance(code, int) and code:  # click returns an Exit's status in this mode
            sys.exit(code)
    except click.exceptions.Abort:
        click.echo("stereopipe: interrupted", err=True)
        sys.exit(130)
    except click.exceptions.ClickException as exc:
        if isinstance(exc, click.exceptions.UsageError):
            exc.show()  # usage, then the error: click's layout for exit status 2
        else:  # a command's own error: the one-line form of every other error
            click.echo(f"stereopipe: error: {' '.join(exc.format_message().split())}", err=True)
        sys.exit(exc.exit_code)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        click.echo("stereopipe: interrupted", err=True)
        sys.exit(130)
    except SystemExit as exc:
        if exc.code == 128 + signal.SIGTERM:
            click.echo("stereopipe: terminated", err=True)
        raise
    except Exception as exc:
        if not is_user_error(exc):
            raise
        click.echo(f"stereopipe: error: {_one_line(exc)}", err=True)
        sys.exit(1)


def _one_line(exc: BaseException) -> str:
    """The message of a user error as one line; an OSError names its file and the reason."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return " ".join(str(exc).split("\n")).strip() or type(exc).__name__


__all__ = ["cli", "main"]
