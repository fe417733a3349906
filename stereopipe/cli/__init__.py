"""The ``stereopipe`` command: a thin shell over the library's stages.

Every user-caused error (project exception types, missing files) becomes one line on stderr and
exit status 1; usage errors exit with 2 (click's convention).
"""

from __future__ import annotations

import sys

import click

from stereopipe.cli.app import cli


def user_error_types() -> tuple[type[BaseException], ...]:
    """Exception types whose message is shown to the user as one line."""
    from calib.errors import CalibrationError
    from cfpnet.errors import CFPNetError
    from stereopipe.errors import StereopipeError

    return (StereopipeError, CalibrationError, CFPNetError, FileNotFoundError, PermissionError)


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
    except user_error_types() as exc:
        click.echo(f"stereopipe: error: {exc}", err=True)
        sys.exit(1)
    except KeyboardInterrupt:
        click.echo("stereopipe: interrupted", err=True)
        sys.exit(130)


__all__ = ["cli", "main"]
