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
)


def is_user_error(exc: BaseException) -> bool:
    """True for errors a user can cause (the project's error types, missing or unreadable files).

    A project error type is looked up only if its module is loaded (an exception of it cannot exist
    otherwise), so reporting a calibration error does not import cfpnet and torch.
    """
    if isinstance(exc, (FileNotFoundError, PermissionError)):
        return True
    for module, name in _USER_ERRORS:
        loaded = sys.modules.get(module)
        if loaded is not None and isinstance(exc, getattr(loaded, name)):
            return True
    return False


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
    """Warnings reach the user as one plain line (they are also recorded in report.json)."""
    click.echo(f"stereopipe: warning: {message}", err=True)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``stereopipe`` console script."""
    import warnings

    warnings.showwarning = _show_warning
    try:
        cli.main(args=argv, prog_name="stereopipe", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("stereopipe: aborted", err=True)
        sys.exit(130)
    except click.exceptions.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        click.echo("stereopipe: interrupted", err=True)
        sys.exit(130)
    except Exception as exc:
        if not is_user_error(exc):
            raise
        click.echo(f"stereopipe: error: {exc}", err=True)
        sys.exit(1)


__all__ = ["cli", "main"]
