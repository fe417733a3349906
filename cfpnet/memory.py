"""Placeholder, replaced below."""

from __future__ import annotations


def estimate_memory(config, height: int, width: int, batch: int = 1, dtype=None) -> int:
    raise NotImplementedError
