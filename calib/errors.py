"""Exception types for calibration problems a user can cause."""

from __future__ import annotations


class CalibrationError(ValueError):
    """A calibration file or model is unreadable, inconsistent or degenerate.

    The message names the file (when there is one), the field and what was expected.
    """

    def __init__(self, message: str, path: str | None = None, field: str | None = None) -> None:
        self.path = path
        self.field = field
        parts = []
        if path:
            parts.append(str(path))
        if field:
            parts.append(f"field '{field}'")
        prefix = ": ".join(parts)
        super().__init__(f"{prefix}: {message}" if prefix else message)


class FileReadError(ValueError):
    """An input file cannot be read safely: missing, not a regular file (FIFO, device, folder), too large,
    not an image of a supported format, more pixels than allowed, corrupt. The message names the file."""
