"""Frames from pairs of image files (``stereopipe process LEFT RIGHT``)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from calib.image_file import DEFAULT_MAX_PIXELS
from stereopipe.images import read_image
from stereopipe.sources import FrameSource

#: names a sequence frame's folder may not take (the run's own files)
RESERVED_NAMES = frozenset({"report.json", "report.html", "index.html", "plotly.min.js", ".stereopipe"})


def distinct_folders(bases: list[str]) -> list[str]:
    """One distinct folder name per base name: ``_2``, ``_3``... appended where names collide or a name is
    one of the run's own (:data:`RESERVED_NAMES`), ``_`` prefixed to a hidden (dot) name."""
    used: set[str] = set()
    names = []
    for base in bases:
        base = base or "frame"
        if base.startswith("."):
            base = "_" + base
        name, k = base, 2
        while name in used or name in RESERVED_NAMES:
            name, k = f"{base}_{k}", k + 1
        used.add(name)
        names.append(name)
    return names


def frame_folders(pairs: list[tuple[Path, Path]]) -> list[str]:
    """One distinct folder name per frame: the left image's stem, made distinct by :func:`distinct_folders`."""
    return distinct_folders([Path(left).stem for left, _right in pairs])


def file_pair_sources(pairs: list[tuple[Path, Path]], max_pixels: int = DEFAULT_MAX_PIXELS) -> list[FrameSource]:
    """One :class:`FrameSource` per (left, right) image file pair, each image decoded once when read."""

    def reader(left: Path, right: Path) -> Callable[[], tuple[np.ndarray, np.ndarray]]:
        return lambda: (read_image(left, max_pixels), read_image(right, max_pixels))

    return [
        FrameSource(name=Path(left).stem, folder=folder, read=reader(left, right), labels=(str(left), str(right)),
                    info={"left": str(left), "right": str(right)})
        for (left, right), folder in zip(pairs, frame_folders(pairs), strict=True)
    ]
