"""The project's exception types for problems a user can cause.

The CLI turns each of these into one line on stderr and a non-zero exit. Calibration problems raise
:class:`calib.CalibrationError`, network problems :class:`cfpnet.CFPNetError`; both are caught too.
"""

from __future__ import annotations

from calib.errors import CalibrationError


class StereopipeError(Exception):
    """Base class of stereopipe's user-facing errors. The message is meant to be shown as is."""


class InputError(StereopipeError, ValueError):
    """An input file is missing, unreadable or inconsistent (e.g. images of different sizes)."""


class ConfigError(StereopipeError, ValueError):
    """A pipeline configuration (YAML or CLI options) is invalid."""


class EmptyResultError(StereopipeError):
    """A stage produced nothing usable (e.g. no valid disparity, an empty point cloud)."""


class OutputError(StereopipeError):
    """The output folder cannot be used or written (not a folder, not writable, locked, disk full)."""


class MatcherError(StereopipeError):
    """A disparity matcher could not run (no weights, too large for memory, device failure)."""


__all__ = ["CalibrationError", "ConfigError", "EmptyResultError", "InputError", "MatcherError", "OutputError",
           "StereopipeError"]
