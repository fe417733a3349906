"""Atomic file writes (the one implementation lives in :mod:`calib.atomic`, the lowest package)."""

from calib.atomic import atomic_path

__all__ = ["atomic_path"]
