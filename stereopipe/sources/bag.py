"""Stereo frames from a ROS bag: two image topics synchronised by their header stamps.

Reads ROS 1 bags (``.bag``) and ROS 2 bags (a folder with ``metadata.yaml``, sqlite3 or MCAP storage, or a
single ``.db3``/``.mcap`` file) through the pure-Python ``rosbags`` library (the ``ros`` extra), imported only
when a bag is opened. Image topics carry ``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage``
(:mod:`stereopipe.sources.ros_image`).

The bag is read twice, in bag-time order, holding only a few messages at a time:

1. a scan deserializes every message of the two image topics (and of the ``camera_info`` topics when the
   calibration comes from the bag) for its stamp; a message that does not deserialize is counted and
   reported, and cannot be synchronised;
2. the stamps are matched (:func:`match_stamps`: nearest neighbour within the tolerance, each message used
   at most once), and a second pass yields one :class:`~stereopipe.sources.FrameSource` per synchronised
   pair, in left-stamp order, named ``<index>_<sec>.<nsec>`` after the left stamp.

Example:
    >>> with BagFrames("run.bag", BagSelection("/stereo/left/image_raw", "/stereo/right/image_raw")) as bag:
    ...     calibration = bag.calibration()          # from /stereo/{left,right}/camera_info
    ...     for source in bag:
    ...         left, right = source.read()
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from calib.image_file import DEFAULT_MAX_PIXELS
from calib.model import StereoCalibration
from stereopipe.errors import InputError, StereopipeError
from stereopipe.sources import FrameSource
from stereopipe.sources.ros_image import COMPRESSED, IMAGE_TYPES, message_to_rgb

CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
#: image_transport suffixes stripped from an image topic before looking for its camera_info
_TRANSPORTS = ("compressed", "theora", "compressedDepth", "zstd", "ffmpeg")
#: most unreadable messages listed one by one in the report (all are counted)
_MAX_LISTED = 50
_SIDES = ("left", "right")


@dataclass(frozen=True)
class BagSelection:
    """Which messages of a bag make the stereo frames.

    Attributes:
        left_topic, right_topic: the image topics (``sensor_msgs/Image`` or ``CompressedImage``).
        left_info, right_info: the ``camera_info`` topics (default: ``<namespace>/camera_info`` next to each
            image topic, after stripping a transport suffix such as ``/compressed``).
        sync_tolerance: seconds two stamps may differ by to make a pair.
        start, end: seconds after the bag's first message: only images recorded in ``[start, end)``.
        every: keep every N-th synchronised frame.
        stamps: ``"header"`` (the messages' header stamps) or ``"bag"`` (the recording time), for drivers
            that leave the header stamp at zero.
        max_pixels: most pixels an image may have.
    """

    left_topic: str
    right_topic: str
    left_info: str | None = None
    right_info: str | None = None
    sync_tolerance: float = 0.005
    start: float | None = None
    end: float | None = None
    every: int = 1
    stamps: str = "header"
    max_pixels: int = DEFAULT_MAX_PIXELS

    def __post_init__(self) -> None:
        if not (self.sync_tolerance >= 0):
            raise InputError(f"--sync-tolerance must be >= 0 seconds, got {self.sync_tolerance}")
        if self.every < 1:
            raise InputError(f"--every must be >= 1, got {self.every}")
        if self.start is not None and self.end is not None and self.end <= self.start:
            raise InputError(f"--end ({self.end} s) must be after --start ({self.start} s)")
        if self.stamps not in ("header", "bag"):
            raise InputError(f"stamps must be 'header' or 'bag', got {self.stamps!r}")
        if self.left_topic == self.right_topic:
            raise InputError(f"--left-topic and --right-topic are the same topic {self.left_topic!r}")


def info_topic_candidates(image_topic: str) -> list[str]:
    """Where ROS drivers publish the camera_info of ``image_topic``: ``<ns>/camera_info`` (``ns`` the topic's
    namespace), for a transport topic (``.../image_raw/compressed``) the namespace of the image topic."""
    parts = image_topic.rstrip("/").split("/")
    candidates = []
    if len(parts) > 2 and parts[-1] in _TRANSPORTS:
        candidates.append("/".join(parts[:-2] + ["camera_info"]))
    candidates.append("/".join(parts[:-1] + ["camera_info"]))
    return [c if c.startswith("/") or not image_topic.startswith("/") else "/" + c for c in candidates]


def stamp_text(ns: int) -> str:
    """A stamp in nanoseconds as ``sec.nanosec`` (nine digits)."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return f"{sec}.{nsec:09d}"


def match_stamps(left: np.ndarray, right: np.ndarray, tolerance_ns: int) -> list[tuple[int, int]]:
    """Pairs ``(i, j)`` of left and right stamps (ns) at most ``tolerance_ns`` apart, each used once.

    The closest pairs are taken first (ties: the earlier left); the result is sorted by left stamp.
    """
    left, right = np.asarray(left, np.int64), np.asarray(right, np.int64)
    order = np.argsort(right, kind="stable")
    rs = right[order]
    candidates: list[tuple[int, int, int]] = []
    for i, s in enumerate(left.tolist()):
        lo = int(np.searchsorted(rs, s - tolerance_ns, side="left"))
        hi = int(np.searchsorted(rs, s + tolerance_ns, side="right"))
        candidates.extend((abs(int(rs[k]) - s), i, int(order[k])) for k in range(lo, hi))
    candidates.sort()
    used_l: set[int] = set()
    used_r: set[int] = set()
    pairs = []
    for _d, i, j in candidates:
        if i not in used_l and j not in used_r:
            used_l.add(i)
            used_r.add(j)
            pairs.append((i, j))
    pairs.sort(key=lambda p: (int(left[p[0]]), p[0]))
    return pairs


@dataclass
class _Scan:
    """What the first pass found: per side, (stamp ns, message index, bag time ns) of readable images."""

    stamps: dict[str, list[tuple[int, int, int]]]
    counts: dict[str, int]
    unreadable: list[dict[str, Any]]
    unreadable_count: int
    image_size: tuple[int, int] | None
    infos: dict[str, dict[str, Any]]
    info_changes: dict[str, int]


class BagFrames:
    """The synchronised stereo frames of a bag: iterate for :class:`~stereopipe.sources.FrameSource`
    objects (read while the bag is open), :meth:`calibration` for the rig from its camera_info topics.

    The bag is opened on first use (so an output folder can be checked first) and closed by
    :meth:`close` or the ``with`` block.
    """

    def __init__(self, path: str | Path, selection: BagSelection) -> None:
        self.path = Path(path)
        self.selection = selection
        self.warnings: list[str] = []
        self._reader: Any = None
        self._scan: _Scan | None = None
        self._pairs: list[tuple[int, int]] | None = None
        self._connections: dict[str, list[Any]] = {}
        self._info_topics: dict[str, str | None] = {}
        self._calibration_source: str | None = None
        self._want_infos = False

    # ----------------------------------------------------------------------------------------- opening
    def __enter__(self) -> BagFrames:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the bag (if open)."""
        if self._reader is not None:
            reader, self._reader = self._reader, None
            reader.close()

    def _open(self) -> Any:
        if self._reader is not None:
            return self._reader
        try:
            from rosbags.highlevel import AnyReader, AnyReaderError
            from rosbags.typesys import Stores, get_typestore
        except ImportError:
            raise StereopipeError(
                "reading ROS bags needs the rosbags library: pip install 'stereopipe[ros]'"
            ) from None
        path = self.path
        if not path.exists():
            raise InputError(f"{path}: no such bag (a ROS 1 .bag file or a ROS 2 bag folder)")
        if path.is_file() and path.suffix not in (".bag", ".db3", ".mcap"):
            raise InputError(f"{path}: not a bag (expected a ROS 1 .bag file, a ROS 2 bag folder with "
                             "metadata.yaml, or a .db3/.mcap file)")
        if path.is_dir() and not (path / "metadata.yaml").is_file():
            raise InputError(f"{path}: a folder without metadata.yaml is not a ROS 2 bag")
        try:
            reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
            reader.open()
        except (AnyReaderError, OSError, ValueError, KeyError) as exc:
            raise InputError(f"{path}: cannot open the bag ({exc})") from None
        self._reader = reader
        return reader

    def _topic_connections(self, topic: str, types: tuple[str, ...], what: str) -> list[Any]:
        reader = self._open()
        topics = reader.topics
        info = topics.get(topic)
        if info is None:
            listing = ", ".join(f"{name} ({t.msgtype or 'mixed types'})" for name, t in sorted(topics.items()))
            raise InputError(f"{self.path}: no topic {topic!r} ({what}); the bag has: {listing or 'no topics'}")
        bad = sorted({c.msgtype for c in info.connections if c.msgtype not in types})
        if bad:
            raise InputError(f"{self.path}: topic {topic!r} ({what}) carries {', '.join(bad)}, "
                             f"expected {' or '.join(types)}")
        return list(info.connections)

    def _window(self) -> tuple[int | None, int | None]:
        reader, sel = self._open(), self.selection
        start = None if sel.start is None else reader.start_time + int(round(sel.start * 1e9))
        stop = None if sel.end is None else reader.start_time + int(round(sel.end * 1e9))
        return start, stop

    # ----------------------------------------------------------------------------------------- scanning
    def _resolve_info_topics(self) -> None:
        sel = self.selection
        topics = self._open().topics
        for side, image_topic, given in (("left", sel.left_topic, sel.left_info),
                                         ("right", sel.right_topic, sel.right_info)):
            if given is not None:
                self._connections[f"{side}_info"] = self._topic_connections(given, (CAMERA_INFO,),
                                                                             f"--{side}-info")
                self._info_topics[side] = given
                continue
            candidates = info_topic_candidates(image_topic)
            found = next((c for c in candidates if c in topics), None)
            if found is None:
                infos = sorted(name for name, t in topics.items() if t.msgtype == CAMERA_INFO)
                raise InputError(
                    f"{self.path}: no --calib given and no camera_info topic for {image_topic!r} "
                    f"(looked for {', '.join(candidates)}; camera_info topics in the bag: "
                    f"{', '.join(infos) or 'none'}): pass --calib CALIB or --{side}-info TOPIC"
                )
            self._connections[f"{side}_info"] = self._topic_connections(found, (CAMERA_INFO,), f"{side} camera_info")
            self._info_topics[side] = found

    def _ensure_scan(self) -> _Scan:
        if self._scan is not None:
            return self._scan
        from calib.formats.ros import camera_info_mapping, same_camera_info
        from calib.image_file import header_size

        sel, reader = self.selection, self._open()
        for side, topic in zip(_SIDES, (sel.left_topic, sel.right_topic), strict=True):
            self._connections[side] = self._topic_connections(topic, IMAGE_TYPES, f"--{side}-topic")
        if self._want_infos:
            self._resolve_info_topics()
        role_owner = {(id(c.owner), c.id): side for side in _SIDES for c in self._connections[side]}
        info_role = {(id(c.owner), c.id): side for side in _SIDES for c in self._connections.get(f"{side}_info", [])}
        scan = _Scan({s: [] for s in _SIDES}, {s: 0 for s in _SIDES}, [], 0, None, {}, {s: 0 for s in _SIDES})
        start, stop = self._window()

        def note_info(side: str, conn: Any, raw: bytes) -> None:
            try:
                mapping = camera_info_mapping(reader.deserialize(raw, conn.msgtype))
            except Exception:  # noqa: BLE001 - a broken camera_info message is skipped, the next one used
                return
            if side not in scan.infos:
                scan.infos[side] = mapping
            elif not same_camera_info(scan.infos[side], mapping):
                scan.info_changes[side] += 1

        conns = [c for side in _SIDES for c in self._connections[side]]
        info_conns = [c for side in _SIDES for c in self._connections.get(f"{side}_info", [])]
        for conn, bag_time, raw in reader.messages(connections=conns + info_conns, start=start, stop=stop):
            key = (id(conn.owner), conn.id)
            if key in info_role:
                note_info(info_role[key], conn, raw)
                continue
            side = role_owner[key]
            index = scan.counts[side]
            scan.counts[side] += 1
            try:
                msg = reader.deserialize(raw, conn.msgtype)
                stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            except Exception as exc:  # noqa: BLE001 - a corrupt message is reported and skipped
                scan.unreadable_count += 1
                if len(scan.unreadable) < _MAX_LISTED:
                    scan.unreadable.append({"topic": conn.topic, "index": index, "bag_time": stamp_text(bag_time),
                                            "error": " ".join(str(exc).split()) or type(exc).__name__})
                continue
            if sel.stamps == "bag":
                stamp = int(bag_time)
            scan.stamps[side].append((stamp, index, int(bag_time)))
            if scan.image_size is None and side == "left":
                if conn.msgtype == COMPRESSED:
                    try:
                        scan.image_size = header_size(np.asarray(msg.data, np.uint8)[: 256 << 10].tobytes())
                    except ValueError:
                        pass
                elif int(msg.width) > 0 and int(msg.height) > 0:
                    scan.image_size = (int(msg.width), int(msg.height))
        if info_conns and (start is not None or stop is not None) and len(scan.infos) < 2:
            for conn, _t, raw in reader.messages(connections=info_conns):  # camera_info outside the window
                side = info_role[(id(conn.owner), conn.id)]
                if side not in scan.infos:
                    note_info(side, conn, raw)
                if len(scan.infos) == 2:
                    break
        self._scan = scan
        tol = int(round(sel.sync_tolerance * 1e9))
        left = np.array([s for s, _i, _t in scan.stamps["left"]], np.int64)
        right = np.array([s for s, _i, _t in scan.stamps["right"]], np.int64)
        self._pairs = match_stamps(left, right, tol)
        if scan.unreadable_count:
            self.warnings.append(f"{scan.unreadable_count} image message(s) could not be read and were skipped "
                                 f"(listed in report.json)")
        return scan

    # ----------------------------------------------------------------------------------------- results
    def image_size(self) -> tuple[int, int] | None:
        """(width, height) of the first readable left image (None if none said)."""
        return self._ensure_scan().image_size

    def calibration(self) -> StereoCalibration:
        """The rig from the first message of each camera_info topic (see :mod:`calib.formats.ros`).

        Raises:
            InputError: no camera_info topic or message for a side (the message lists the bag's camera_info
                topics); CalibrationError for an unusable camera_info.
        """
        from calib.formats._common import ReadOptions
        from calib.formats.ros import rig_from_camera_infos

        if self._scan is None:
            self._want_infos = True
        elif not self._connections.get("left_info"):
            self._want_infos, self._scan = True, None  # scanned without the camera_info topics: scan again
        scan = self._ensure_scan()
        where = {s: f"{self.path}:{self._info_topics[s]}" for s in _SIDES}
        for side in _SIDES:
            if side not in scan.infos:
                raise InputError(f"{where[side]}: no readable camera_info message: pass --calib CALIB")
            if scan.info_changes[side]:
                self.warnings.append(f"{where[side]}: camera_info changed {scan.info_changes[side]} time(s) during "
                                     "the bag; the first message is used for every frame")
        calib = rig_from_camera_infos(scan.infos["left"], scan.infos["right"], where["left"], where["right"],
                                      ReadOptions(image_size=scan.image_size))
        self._calibration_source = f"camera_info {self._info_topics['left']} + {self._info_topics['right']}"
        return calib

    def pairs(self) -> list[tuple[int, int]]:
        """The selected synchronised pairs (indices into the scanned left and right stamps)."""
        self._ensure_scan()
        assert self._pairs is not None
        return self._pairs[:: self.selection.every]

    def __len__(self) -> int:
        return len(self.pairs())

    def __iter__(self) -> Iterator[FrameSource]:
        scan, sel, reader = self._ensure_scan(), self.selection, self._open()
        assert self._pairs is not None
        every = sel.every
        wanted: dict[tuple[str, int], int] = {}
        meta: dict[int, tuple[tuple[int, int, int], tuple[int, int, int]]] = {}
        for k, (i, j) in enumerate(self._pairs):
            if k % every:
                continue
            left, right = scan.stamps["left"][i], scan.stamps["right"][j]
            wanted[("left", left[1])] = k
            wanted[("right", right[1])] = k
            meta[k] = (left, right)
        if not meta:
            raise InputError(self.describe_empty())
        role_owner = {(id(c.owner), c.id): side for side in _SIDES for c in self._connections[side]}
        conns = [c for side in _SIDES for c in self._connections[side]]
        counts = {s: 0 for s in _SIDES}
        pending: dict[int, dict[str, tuple[Any, bytes]]] = {}
        order = sorted(meta)
        position = 0
        start, stop = self._window()
        for conn, _bag_time, raw in reader.messages(connections=conns, start=start, stop=stop):
            side = role_owner[(id(conn.owner), conn.id)]
            index = counts[side]
            counts[side] += 1
            k = wanted.get((side, index))
            if k is None:
                continue
            pending.setdefault(k, {})[side] = (conn, raw)
            while position < len(order) and len(pending.get(order[position], {})) == 2:
                k = order[position]
                yield self._source(k, meta[k], pending.pop(k))
                position += 1
        for k in sorted(pending):  # only if the second pass saw fewer messages than the first
            if len(pending[k]) == 2:
                yield self._source(k, meta[k], pending[k])

    def _source(self, k: int, meta: tuple[tuple[int, int, int], tuple[int, int, int]],
                messages: dict[str, tuple[Any, bytes]]) -> FrameSource:
        sel, reader = self.selection, self._reader
        (ls, _li, _lt), (rs, _ri, _rt) = meta
        labels = (f"{self.path}:{messages['left'][0].topic} @ {stamp_text(ls)}",
                  f"{self.path}:{messages['right'][0].topic} @ {stamp_text(rs)}")

        def read() -> tuple[np.ndarray, np.ndarray]:
            if reader is None or self._reader is None:
                raise InputError(f"{self.path}: the bag is closed; read a frame while iterating")
            images = []
            for side, label in zip(_SIDES, labels, strict=True):
                conn, raw = messages[side]
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception as exc:  # noqa: BLE001
                    raise InputError(f"{label}: cannot deserialize the {conn.msgtype} message ({exc})") from None
                images.append(message_to_rgb(msg, conn.msgtype, label, sel.max_pixels))
            return images[0], images[1]

        name = f"{k:06d}_{stamp_text(ls)}"
        info = {"index": k, "left_stamp": stamp_text(ls), "right_stamp": stamp_text(rs),
                "stamp_difference_s": (rs - ls) / 1e9}
        return FrameSource(name=name, folder=name, read=read, labels=labels, info=info)

    def report(self) -> dict[str, Any]:
        """The run's bag fields for ``report.json``: topics, message counts, synchronisation, what was skipped."""
        scan, sel = self._ensure_scan(), self.selection
        assert self._pairs is not None
        matched = len(self._pairs)
        readable = {s: len(scan.stamps[s]) for s in _SIDES}
        return {
            "bag": str(self.path),
            "topics": {"left": sel.left_topic, "right": sel.right_topic},
            "calibration": self._calibration_source,
            "stamps": sel.stamps,
            "sync_tolerance_s": sel.sync_tolerance,
            "window_s": [sel.start, sel.end],
            "every": sel.every,
            "messages": dict(scan.counts),
            "synchronised": matched,
            "selected": len(self.pairs()),
            "unmatched": {s: readable[s] - matched for s in _SIDES},
            "unreadable": scan.unreadable_count,
            "unreadable_messages": scan.unreadable,
            "warnings": list(self.warnings),
        }

    def describe_empty(self) -> str:
        """Why no frame was synchronised, in one line (counts and the closest stamps)."""
        scan, sel = self._ensure_scan(), self.selection
        left = np.array([s for s, _i, _t in scan.stamps["left"]], np.int64)
        right = np.array([s for s, _i, _t in scan.stamps["right"]], np.int64)
        text = (f"{self.path}: no synchronised frames: {scan.counts['left']} message(s) on {sel.left_topic}, "
                f"{scan.counts['right']} on {sel.right_topic}")
        if scan.unreadable_count:
            text += f", {scan.unreadable_count} unreadable"
        if left.size and right.size:
            rs = np.sort(right)
            idx = np.clip(np.searchsorted(rs, left), 1, max(rs.size - 1, 1))
            gaps = np.minimum(np.abs(left - rs[idx - 1]), np.abs(left - rs[np.minimum(idx, rs.size - 1)]))
            text += (f"; the closest stamps are {gaps.min() / 1e9:.6f} s apart, more than --sync-tolerance "
                     f"{sel.sync_tolerance} s")
        return text
