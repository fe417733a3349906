"""Stereo frames from video: one side-by-side (or top-bottom) stereo video, or a left and a right video.

Videos are decoded by OpenCV's ``VideoCapture`` (whatever codecs its FFmpeg build has), frame by frame; a
pair of videos is paired by frame index. The path is checked to be a regular file first (a FIFO or device
is refused, not read forever). A frame that cannot be decoded is reported and skipped; the video ends at
the first frame that cannot be grabbed. Frames are named by their index in the video (``000012``).

Layouts of a single stereo video (:data:`SBS_LAYOUTS`): ``lr`` left half = left camera, ``rl`` the other
way round, ``tb`` top half = left camera. A "half side-by-side" video (each eye squeezed to half width) needs
``--rescale-calibration`` (the intrinsics are scaled to the frame's size in x and y separately).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from calib.image_file import DEFAULT_MAX_PIXELS
from stereopipe.errors import InputError
from stereopipe.sources import FrameSource

SBS_LAYOUTS = ("lr", "rl", "tb")


@dataclass(frozen=True)
class VideoSelection:
    """Which frames of a video to use.

    Attributes:
        start, end: seconds from the video's start: only frames in ``[start, end)`` (needs a frame rate).
        every: keep every N-th frame (counted from ``start``).
        max_pixels: most pixels a video frame may have.
    """

    start: float | None = None
    end: float | None = None
    every: int = 1
    max_pixels: int = DEFAULT_MAX_PIXELS

    def __post_init__(self) -> None:
        if self.every < 1:
            raise InputError(f"--every must be >= 1, got {self.every}")
        if self.start is not None and self.start < 0:
            raise InputError(f"--start must be >= 0 seconds, got {self.start}")
        if self.start is not None and self.end is not None and self.end <= self.start:
            raise InputError(f"--end ({self.end} s) must be after --start ({self.start} s)")


class _Video:
    """One opened video file."""

    def __init__(self, path: Path, max_pixels: int) -> None:
        import cv2

        from calib.errors import FileReadError
        from calib.image_file import check_regular_file

        try:
            check_regular_file(path, "a video")
        except FileReadError as exc:
            raise InputError(str(exc)) from None
        self.path = path
        try:
            self.capture = cv2.VideoCapture(str(path))
        except (UnicodeError, cv2.error) as exc:
            raise InputError(f"{path}: cannot open the video ({exc})") from None
        if not self.capture.isOpened():
            raise InputError(f"{path}: cannot open the video (not a video, or a codec OpenCV's build lacks)")
        self.width = int(self.capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(self.capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.fps = float(self.capture.get(cv2.CAP_PROP_FPS) or 0.0)
        self.declared = max(int(self.capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0), 0)
        if self.width * self.height > max_pixels:
            self.close()
            raise InputError(f"{path}: frames of {self.width}x{self.height} = {self.width * self.height} pixels, "
                             f"more than the limit of {max_pixels} (raise it with --max-pixels)")

    def grab(self) -> bool:
        return bool(self.capture.grab())

    def retrieve(self) -> np.ndarray | None:
        """The grabbed frame as H x W x 3 uint8 RGB (None when it cannot be decoded)."""
        import cv2

        ok, frame = self.capture.retrieve()
        if not ok or frame is None or frame.size == 0:
            return None
        if frame.ndim == 2:
            return np.ascontiguousarray(np.repeat(frame[:, :, None], 3, axis=2))
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2RGB if frame.shape[2] == 4 else cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        self.capture.release()


class VideoFrames:
    """The stereo frames of a side-by-side video (``sbs``) or of two videos (``left`` and ``right``).

    Iterate for :class:`~stereopipe.sources.FrameSource` objects; the videos are opened on first use and
    closed by :meth:`close` or the ``with`` block.
    """

    def __init__(self, *, sbs: str | Path | None = None, left: str | Path | None = None,
                 right: str | Path | None = None, layout: str = "lr",
                 selection: VideoSelection | None = None) -> None:
        if (sbs is None) == (left is None and right is None) or (sbs is None and (left is None or right is None)):
            raise InputError("give a side-by-side video (--sbs VIDEO) or two videos (--left-video A --right-video B)")
        if layout not in SBS_LAYOUTS:
            raise InputError(f"--sbs-layout must be one of {', '.join(SBS_LAYOUTS)}, got {layout!r}")
        self.paths = [Path(sbs)] if sbs is not None else [Path(left), Path(right)]  # type: ignore[arg-type]
        self.sbs = sbs is not None
        self.layout = layout
        self.selection = selection if selection is not None else VideoSelection()
        self.warnings: list[str] = []
        self._videos: list[_Video] | None = None
        self._read = 0
        self._undecodable = 0

    def __enter__(self) -> VideoFrames:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the videos (if open)."""
        for video in self._videos or []:
            video.close()
        self._videos = None

    def _open(self) -> list[_Video]:
        if self._videos is None:
            videos: list[_Video] = []
            try:
                for path in self.paths:
                    videos.append(_Video(path, self.selection.max_pixels))
            except InputError:
                for video in videos:
                    video.close()
                raise
            self._videos = videos
            if self.sbs:
                v = videos[0]
                half = v.height if self.layout == "tb" else v.width
                if half % 2:
                    axis = "height" if self.layout == "tb" else "width"
                    raise InputError(f"{v.path}: frame {axis} {half} is odd: not a {self.layout} stereo video "
                                     "(see --sbs-layout)")
            elif (videos[0].width, videos[0].height) != (videos[1].width, videos[1].height):
                a, b = videos
                raise InputError(f"{a.path} is {a.width}x{a.height} but {b.path} is {b.width}x{b.height}: "
                                 "a stereo pair needs videos of the same size")
        return self._videos

    def image_size(self) -> tuple[int, int]:
        """(width, height) of one camera's image."""
        v = self._open()[0]
        if not self.sbs:
            return v.width, v.height
        return (v.width, v.height // 2) if self.layout == "tb" else (v.width // 2, v.height)

    def _fps(self) -> float:
        fps = self._open()[0].fps
        if fps <= 0 and (self.selection.start is not None or self.selection.end is not None):
            raise InputError(f"{self.paths[0]}: the video does not state its frame rate: --start/--end need one")
        return fps

    def _frame_range(self) -> tuple[int, int | None]:
        sel, fps = self.selection, self._fps()
        first = 0 if sel.start is None else int(math.ceil(sel.start * fps - 1e-9))
        stop = None if sel.end is None else int(math.ceil(sel.end * fps - 1e-9))
        return first, stop

    def expected_count(self) -> int | None:
        """How many frames the selection holds by the videos' declared frame counts (None: not declared)."""
        videos = self._open()
        declared = min(v.declared for v in videos)
        if declared <= 0:
            return None
        first, stop = self._frame_range()
        last = declared if stop is None else min(stop, declared)
        return max(0, math.ceil((last - first) / self.selection.every))

    def _split(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, w = frame.shape[:2]
        if self.layout == "tb":
            return frame[: h // 2], frame[h // 2: 2 * (h // 2)]
        a, b = frame[:, : w // 2], frame[:, w // 2: 2 * (w // 2)]
        return (b, a) if self.layout == "rl" else (a, b)

    def __iter__(self) -> Iterator[FrameSource]:
        videos, sel = self._open(), self.selection
        fps = self._fps()
        first, stop = self._frame_range()
        index = 0
        while stop is None or index < stop:
            grabbed = [v.grab() for v in videos]
            if not all(grabbed):
                if any(grabbed):
                    ended = self.paths[grabbed.index(False)]
                    self.warnings.append(f"{ended} ended after {index} frames, before the other video: "
                                         "the remaining frames of the other are not used")
                break
            if index >= first and (index - first) % sel.every == 0:
                images = [v.retrieve() for v in videos]
                self._read += 1
                yield self._source(index, fps, images)
            index += 1
        declared = min(v.declared for v in videos)
        if stop is None and declared and index < declared:
            self.warnings.append(f"{self.paths[0]}: the video ended at frame {index} of the {declared} its header "
                                 "declares (truncated or corrupt file?)")

    def _source(self, index: int, fps: float, images: list[np.ndarray | None]) -> FrameSource:
        name = f"{index:06d}"
        labels = ((f"{self.paths[0]} frame {index} (left)", f"{self.paths[0]} frame {index} (right)") if self.sbs
                  else (f"{self.paths[0]} frame {index}", f"{self.paths[1]} frame {index}"))
        whole = [f"{self.paths[0]} frame {index}"] if self.sbs else list(labels)
        missing = [label for label, image in zip(whole, images, strict=True) if image is None]

        def read() -> tuple[np.ndarray, np.ndarray]:
            if missing:
                self._undecodable += 1
                raise InputError(f"{missing[0]}: the frame cannot be decoded (corrupt video data)")
            if self.sbs:
                left, right = self._split(images[0])  # type: ignore[arg-type]
                return np.ascontiguousarray(left), np.ascontiguousarray(right)
            return images[0], images[1]  # type: ignore[return-value]

        info: dict[str, Any] = {"frame_index": index}
        if fps > 0:
            info["time_s"] = index / fps
        return FrameSource(name=name, folder=name, read=read, labels=labels, info=info)

    def report(self) -> dict[str, Any]:
        """The run's video fields for ``report.json``."""
        videos = self._videos or []
        out: dict[str, Any] = {
            "video": str(self.paths[0]) if self.sbs else {"left": str(self.paths[0]), "right": str(self.paths[1])},
            "fps": videos[0].fps if videos else None,
            "frames_declared": [v.declared for v in videos],
            "frames_selected": self._read,
            "frames_undecodable": self._undecodable,
            "every": self.selection.every,
            "window_s": [self.selection.start, self.selection.end],
            "warnings": list(self.warnings),
        }
        if self.sbs:
            out["layout"] = self.layout
        return out
