"""Exception types of the cfpnet package."""

from __future__ import annotations


class CFPNetError(Exception):
    """A user-facing problem with the network: bad configuration, checkpoint mismatch, bad data."""


class CheckpointError(CFPNetError):
    """A checkpoint is unreadable or does not fit the configuration it is loaded into."""


class DatasetError(CFPNetError, ValueError):
    """A dataset folder does not have the expected layout or a file is unreadable."""
