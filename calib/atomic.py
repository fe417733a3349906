"""Atomic file writes: write to a temporary file in the same folder, then rename (used by every writer)."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


def c_safe(path: str | os.PathLike) -> bool:
    """True if ``path`` can be handed to a C library (OpenCV, Open3D) as UTF-8: False for names holding
    bytes that are not valid UTF-8 (Python keeps them as surrogate escapes; OpenCV's binding crashes)."""
    try:
        os.fspath(path).encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it is renamed onto ``path``.

    On an exception the temporary file is removed and ``path`` is left untouched, so a failed
    write never leaves a half-written output. ``suffix`` defaults to the target's own suffix (some
    writers, e.g. OpenCV and Open3D, choose the format from it). The yielded path is always valid
    UTF-8, so C writers can take it: where the target's folder has a name that is not, the path goes
    through the folder's descriptor (``/proc/self/fd/N/...``).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    ext = suffix if suffix is not None else target.suffix
    if not c_safe(ext):
        ext = ""
    dir_fd = None
    if c_safe(target.parent) and c_safe(target.stem):
        fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=ext, dir=target.parent)
        os.close(fd)
        tmp_path, name = Path(tmp), Path(tmp).name
    else:
        dir_fd = os.open(target.parent, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        name = f".tmp-{os.getpid()}-{id(target)}{ext}"
        os.close(os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600, dir_fd=dir_fd))
        tmp_path = Path(f"/proc/self/fd/{dir_fd}/{name}")
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp creates 0600; outputs get the usual permissions
        yield tmp_path
        if dir_fd is None:
            os.replace(tmp_path, target)
        else:
            os.replace(name, target.name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            if dir_fd is None:
                tmp_path.unlink()
            else:
                os.unlink(name, dir_fd=dir_fd)
        raise
    finally:
        if dir_fd is not None:
            os.close(dir_fd)
