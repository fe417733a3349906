"""All-or-nothing output folders: a run's files appear together, or the folder keeps the previous run's.

Layout of an output folder ``OUT`` (all inside it, so ``OUT`` may be a mount point)::

    OUT/.stereopipe/lock              held (flock) by the process writing OUT; a second writer is refused
    OUT/.stereopipe/runs/<run id>/    one folder per run: every file a run writes goes here first
    OUT/.stereopipe/current           symbolic link -> runs/<run id> of the last complete run
    OUT/disparity.pfm                 symbolic link -> .stereopipe/current/disparity.pfm (one per output)

A run writes into its own ``runs/<id>`` folder, flushes it to disk, makes sure ``OUT`` has a link for each
of its top-level names, and then replaces ``current`` by one ``rename`` of a new link: that is the commit.
Before it, every name in ``OUT`` resolves into the previous run (or to nothing: a link whose name the
previous run did not write dangles, which reads as "no such file"); after it, every name resolves into the
new run, and names only the previous run wrote dangle until they are removed. A process killed at any
step (SIGKILL included) therefore leaves either the old or the new set of outputs visible, never a mix; the
next run removes what a killed run left (its unfinished ``runs/`` folder, dangling links).

Files of other programs in ``OUT`` are left alone. Only stereopipe's own links (``NAME`` ->
``.stereopipe/current/NAME``) are ever replaced: anything else with an output's name (a user's file, folder
or link, or a plain file of a stereopipe version before this layout, which cannot be told apart) makes the
run refuse before the commit, naming it, with ``OUT`` as it was.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

from stereopipe.errors import OutputError

META = ".stereopipe"
CURRENT = "current"


def check_output_dir(out_dir: str | os.PathLike) -> tuple[Path, bool]:
    """Find ``-o`` problems before any work: ``OUT`` exists and is not a folder, a parent is a file, the
    folder cannot be created or written. Creates ``OUT`` (and its parents) when missing.

    Returns:
        ``(OUT, created)``: the folder, and whether it was created here.

    Raises:
        OutputError: one line naming the user's path.
    """
    root = Path(out_dir)
    existed = root.is_dir()
    if root.exists() and not existed:
        raise OutputError(f"{root}: exists and is not a folder (the output folder, -o)")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise OutputError(f"{root}: a part of the path exists and is not a folder (the output folder, -o)") from None
    except OSError as exc:
        raise OutputError(f"{root}: cannot create the output folder ({_reason(exc)})") from None
    if not os.access(root, os.W_OK | os.X_OK):
        raise OutputError(f"{root}: the output folder is not writable (permission denied)")
    return root, not existed


class OutputTransaction:
    """Write a run's outputs into ``OUT`` all-or-nothing (module docstring).

    Usage::

        with OutputTransaction(out_dir) as staging:   # lock taken, leftovers of killed runs removed
            write_files_into(staging)                 # any exception: nothing becomes visible
        # here every file written into staging is visible in out_dir

    Raises:
        OutputError: the folder is unusable, locked by another process, or a write failed (naming ``OUT``).
    """

    def __init__(self, out_dir: str | os.PathLike, names: Iterable[str] = ()) -> None:
        """``names``: outputs the run will write, checked for foreign items when the lock is taken (before
        any work); every staged name is checked again at the commit."""
        self.root, self._created = check_output_dir(out_dir)
        self.meta = self.root / META
        self.staging: Path | None = None
        self._lock_fd: int | None = None
        self._names = tuple(names)

    # -- lock ----------------------------------------------------------------------------------------
    def acquire(self) -> None:
        """Take the folder's lock (non-blocking) and clean what killed runs left."""
        import fcntl

        try:
            (self.meta / "runs").mkdir(parents=True, exist_ok=True)
            fd = os.open(self.meta / "lock", os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise OutputError(f"{self.root}: cannot prepare the output folder ({_reason(exc)})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "another process"
            os.close(fd)
            raise OutputError(f"{self.root}: another stereopipe process (pid {holder}) is writing this output "
                              "folder; wait for it or choose another -o") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        self._lock_fd = fd
        try:
            self.refuse_foreign(self._names)
        except OutputError:
            self.release()
            if self._committed_target() is None:
                self._remove_meta()  # leave OUT as it was
            raise
        self.clean()

    def release(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing drops the flock
            self._lock_fd = None

    # -- transaction ----------------------------------------------------------------------------------
    def __enter__(self) -> Path:
        self.acquire()
        run_id = time.strftime("%Y%m%dT%H%M%S") + f"-{os.getpid()}-{time.monotonic_ns() % 10**9}"
        self.staging = self.meta / "runs" / run_id
        try:
            self.staging.mkdir()
        except OSError as exc:
            self.release()
            raise OutputError(f"{self.root}: cannot write outputs ({_reason(exc)})") from None
        return self.staging

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                try:
                    self.commit()
                except OSError as err:
                    raise OutputError(f"{self.root}: cannot write outputs ({_reason(err)})") from None
            elif isinstance(exc, OSError):
                raise OutputError(f"{self.root}: cannot write outputs ({_reason(exc)})") from None
        finally:
            if self.staging is not None and self._committed_target() != self.staging:
                shutil.rmtree(self.staging, ignore_errors=True)
            self.release()
            if self._committed_target() is None:  # nothing was ever committed here: leave no trace
                self._remove_meta()
                if self._created:
                    with contextlib.suppress(OSError):
                        self.root.rmdir()  # only if empty

    def commit(self) -> None:
        """Make the staged run the visible one (the steps of the module docstring)."""
        assert self.staging is not None
        _fsync_tree(self.staging)
        names = sorted(p.name for p in self.staging.iterdir())
        self.refuse_foreign(names)
        created: list[Path] = []
        try:
            for name in names:
                self._ensure_link(name, created)
        except BaseException:
            for link in created:  # not committed: these resolve to nothing
                with contextlib.suppress(OSError):
                    link.unlink()
            raise
        _fsync_dir(self.root)
        tmp = self.meta / f"{CURRENT}.new"
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        os.symlink(os.path.join("runs", self.staging.name), tmp)
        os.replace(tmp, self.meta / CURRENT)  # the commit point
        _fsync_dir(self.meta)
        self.clean()

    # -- helpers --------------------------------------------------------------------------------------
    def _link_target(self, name: str) -> str:
        return os.path.join(META, CURRENT, name)

    def _is_ours(self, name: str) -> bool:
        """True when ``OUT/name`` is missing or is this layout's own link for it."""
        path = self.root / name
        try:
            return os.readlink(path) == self._link_target(name)
        except FileNotFoundError:
            return True
        except OSError:  # not a link: a regular file or folder
            return False

    def refuse_foreign(self, names: Iterable[str]) -> None:
        """Raise when any of ``names`` in ``OUT`` is something stereopipe did not put there (a commit
        would replace it); names every such path."""
        foreign = [self.root / n for n in names if not self._is_ours(n)]
        if not foreign:
            return
        shown = ", ".join(map(str, foreign[:5])) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
        one = len(foreign) == 1
        raise OutputError(f"{shown} {'exists' if one else 'exist'} and {'was' if one else 'were'} not written by "
                          f"stereopipe; move {'it' if one else 'them'} away or choose another output folder")

    def _ensure_link(self, name: str, created: list[Path]) -> None:
        """Give ``name`` its link (never replacing anything but the same link)."""
        path = self.root / name
        try:
            os.symlink(self._link_target(name), path)  # fails on anything there, so nothing is clobbered
        except FileExistsError:
            if not self._is_ours(name):  # appeared after refuse_foreign
                self.refuse_foreign([name])
            return
        created.append(path)

    def _remove_meta(self) -> None:
        """Remove ``.stereopipe`` as this class makes it (anything else in it stays, and so does it)."""
        shutil.rmtree(self.meta / "runs", ignore_errors=True)
        for name in ("lock", f"{CURRENT}.new", *(p.name for p in self.meta.glob("link-*"))):
            with contextlib.suppress(OSError):
                (self.meta / name).unlink()
        with contextlib.suppress(OSError):
            self.meta.rmdir()

    def _committed_target(self) -> Path | None:
        link = self.meta / CURRENT
        try:
            return self.meta / os.readlink(link)
        except OSError:
            return None

    def clean(self) -> None:
        """Remove what is not part of the committed run: other ``runs/`` folders (unless staging now),
        dangling output links, temporary links. (``trash/``, where older versions moved foreign files, is
        left alone.)"""
        current = self._committed_target()
        keep = {p for p in (current, self.staging) if p is not None}
        with contextlib.suppress(OSError):
            for run in (self.meta / "runs").iterdir():
                if run not in keep:
                    shutil.rmtree(run, ignore_errors=True)
        for p in self.meta.glob("link-*"):
            with contextlib.suppress(OSError):
                p.unlink()
        with contextlib.suppress(OSError):
            for p in self.root.iterdir():
                if p.is_symlink() and not p.exists() and self._is_ours(p.name):
                    with contextlib.suppress(OSError):
                        p.unlink()


def is_output_link(out_dir: str | os.PathLike, name: str) -> bool:
    """True when ``out_dir/name`` is one of the layout's output links (it resolves into a run's folder)."""
    try:
        return os.readlink(Path(out_dir) / name) == os.path.join(META, CURRENT, name)
    except OSError:
        return False


def committed_run(out_dir: str | os.PathLike) -> Path | None:
    """The folder of the last complete run written into ``out_dir`` (where its output links point), or None
    when no run was ever committed there (a folder never written, or only by runs that were killed or
    failed). This is what makes a run resumable: a committed run is a complete one. Takes no lock."""
    meta = Path(out_dir) / META
    try:
        target = meta / os.readlink(meta / CURRENT)
    except OSError:
        return None
    return target if target.is_dir() else None


@contextlib.contextmanager
def output_transaction(out_dir: str | os.PathLike) -> Iterator[Path]:
    """``with output_transaction(OUT) as staging:`` — see :class:`OutputTransaction`."""
    with OutputTransaction(out_dir) as staging:
        yield staging


def _reason(exc: OSError) -> str:
    if exc.errno == errno.ENOSPC:
        return "no space left on the device"
    if exc.errno == errno.EDQUOT:
        return "disk quota exceeded"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return "permission denied"
    if exc.errno == errno.EROFS:
        return "read-only file system"
    return exc.strerror or str(exc)


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _fsync_tree(root: Path) -> None:
    for dirpath, _dirs, files in os.walk(root):
        for f in files:
            fd = os.open(os.path.join(dirpath, f), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        _fsync_dir(Path(dirpath))
