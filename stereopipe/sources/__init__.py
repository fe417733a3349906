"""Where stereo frames come from: pairs of image files, ROS bags, stereo video.

Each producer yields :class:`FrameSource` objects; :func:`stereopipe.run.process_sources` runs one loop over
them (one output transaction, one summary), whatever they come from:

- :mod:`stereopipe.sources.files`: pairs of image files (``stereopipe process``);
- :mod:`stereopipe.sources.bag`: ROS 1 / ROS 2 bags, left and right image topics synchronised by stamp
  (``stereopipe process-bag``; needs the ``ros`` extra, ``rosbags``);
- :mod:`stereopipe.sources.video`: a side-by-side stereo video or a pair of videos (OpenCV).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class FrameSource:
    """One stereo frame to process.

    Attributes:
        name: the frame's name in the report (a file stem, a stamp).
        folder: the frame's output folder in a sequence (distinct within a run).
        read: returns the (left, right) H x W x 3 uint8 RGB images; raises a user error
            (:class:`stereopipe.errors.InputError`, ...) for an unreadable frame.
        labels: what the left and right images are, for messages (file paths, ``topic @ stamp``).
        info: extra fields for the frame's entry in ``report.json`` (paths, stamps, frame indices).
    """

    name: str
    folder: str
    read: Callable[[], tuple[np.ndarray, np.ndarray]]
    labels: tuple[str, str] = ("left", "right")
    info: Mapping[str, Any] = field(default_factory=dict)


__all__ = ["FrameSource"]
