"""An on-disk cache of rectification maps, so that a sequence of runs builds them once per rig.

Used for the maps that are slow to build (:data:`CACHED_BUILDERS`: torch's, for the Kornia path).

Entries live in ``$XDG_CACHE_HOME/stereopipe/maps/`` (``~/.cache/stereopipe/maps/`` when
``XDG_CACHE_HOME`` is unset), one ``.npz`` file per key: a SHA-256 of the calibration's matrices
(``K1 D1 K2 D2 R T`` as float64 bytes), the image size, ``alpha``, ``zero_disparity`` and the map
builder (``cv2`` or ``kornia``). A file holds the ``2 x H x W x 2`` float32 maps and its own key;
it is written atomically (:func:`calib.atomic.atomic_path`), and one that cannot be read, holds
another key or has the wrong shape is ignored (and rebuilt and rewritten by the caller). At most
:data:`MAX_ENTRIES` files are kept (the least recently used go first).

``STEREOPIPE_CACHE=off`` (or ``0``, ``false``, ``no``) disables the cache; any other value of
``STEREOPIPE_CACHE`` is taken as the cache folder itself.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from pathlib import Path

import numpy as np

from calib.atomic import atomic_path
from calib.model import StereoCalibration

#: most map files kept in the cache folder
MAX_ENTRIES = 32
#: map builders whose maps are stored: torch's are slow to build; OpenCV's build faster than they load
#: (measured in benchmarks/README.md), so they are rebuilt instead
CACHED_BUILDERS = ("kornia",)
#: bump when the file layout or the maps' definition changes
_VERSION = "1"
_OFF = ("off", "0", "false", "no", "")


def cache_dir() -> Path | None:
    """The maps' cache folder, or None when ``STEREOPIPE_CACHE`` disables the cache."""
    setting = os.environ.get("STEREOPIPE_CACHE")
    if setting is not None:
        return None if setting.strip().lower() in _OFF else Path(setting) / "maps"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "stereopipe" / "maps"


def maps_key(calib: StereoCalibration, alpha: float, zero_disparity: bool, builder: str) -> str:
    """Hex digest naming the maps of ``calib`` for these rectification settings and map builder."""
    h = hashlib.sha256(f"stereopipe maps v{_VERSION}".encode())
    for arr in (calib.K1, calib.D1, calib.K2, calib.D2, calib.R, calib.T):
        a = np.ascontiguousarray(arr, dtype=np.float64)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    w, hh = (int(v) for v in calib.image_size)
    h.update(f"size={w}x{hh} alpha={float(alpha)!r} zero_disparity={bool(zero_disparity)} builder={builder}".encode())
    return h.hexdigest()


def load_maps(key: str, image_size: tuple[int, int], folder: Path | None) -> np.ndarray | None:
    """The cached ``2 x H x W x 2`` float32 maps of ``key``, or None (no cache, no entry, a bad entry)."""
    if folder is None:
        return None
    path = folder / f"{key}.npz"
    w, h = image_size
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["key"]) != key:
                return None
            maps = data["maps"]
    except FileNotFoundError:
        return None
    except Exception:  # unreadable or corrupted (any error of the npz reader): rebuilt and rewritten
        return None
    if maps.dtype != np.float32 or maps.shape != (2, h, w, 2):
        return None
    with contextlib.suppress(OSError):
        os.utime(path)  # recently used: kept longest
    return maps


def save_maps(key: str, maps: np.ndarray, folder: Path | None) -> None:
    """Store ``maps`` under ``key`` atomically; a cache that cannot be written is skipped silently."""
    if folder is None:
        return
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with atomic_path(folder / f"{key}.npz") as tmp, open(tmp, "wb") as fh:
            np.savez(fh, key=np.array(key), maps=np.ascontiguousarray(maps, dtype=np.float32))
        _prune(folder)
    except OSError:
        return


def _prune(folder: Path) -> None:
    entries = []
    for p in folder.glob("*.npz"):
        if p.name.startswith("."):  # another writer's temporary file
            continue
        with contextlib.suppress(OSError):
            entries.append((p.stat().st_mtime, p))
    for _, p in sorted(entries, reverse=True)[MAX_ENTRIES:]:
        with contextlib.suppress(OSError):
            p.unlink()
