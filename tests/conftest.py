"""Shared fixtures; the one way tests reach the real data (skipped with a reason when it is absent).

The real data is ``../shared/data`` next to the repository, or the folder ``STEREOPIPE_DATA`` names
(``STEREOPIPE_DATA=/nonexistent pytest`` checks that every test needing it skips cleanly).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("STEREOPIPE_DATA") or REPO / ".." / "shared" / "data").resolve()
EXAMPLE = REPO / "examples" / "teddy"


def data_path(*parts: str | os.PathLike) -> Path:
    """A path under the real data folder (or a path already under it), or skip the test if that data is not
    on this machine."""
    p = DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"real data not available: {p} (expected ../shared/data next to the repository)")
    return p


@pytest.fixture
def shared_data() -> Path:
    """The real data folder (the test is skipped when it is absent)."""
    return data_path()


@pytest.fixture
def one_thread():
    """One torch intra-op thread for tests of tiny tensors (two threads on a shared 2-core machine stall on
    every op); restored afterwards. Use with ``pytestmark = pytest.mark.usefixtures("one_thread")``."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def run_main(capsys, *args: object) -> subprocess.CompletedProcess:
    """``stereopipe.cli.main`` in this process (the console script's code path, no start-up cost): the exit
    status and what it printed, as a CompletedProcess."""
    from stereopipe.cli import main

    capsys.readouterr()
    code = 0
    try:
        main([str(a) for a in args])
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    captured = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, captured.out, captured.err)


@pytest.fixture
def tmpfs(tmp_path: Path):
    """``mount(size, name="mnt") -> Path``: a fresh tmpfs of ``size`` (e.g. "1m") mounted at
    ``tmp_path/name`` (mount points and disk-full tests); unmounted afterwards. Skips without root."""
    mounted: list[Path] = []

    def mount(size: str, name: str = "mnt") -> Path:
        where = tmp_path / name
        where.mkdir(parents=True, exist_ok=True)
        if os.getuid() != 0 or shutil.which("mount") is None:
            pytest.skip("mounting a tmpfs needs root (mount points and disk-full are tested with one)")
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
        mounted.append(where)
        return where

    yield mount
    for m in reversed(mounted):
        subprocess.run(["umount", str(m)], check=False, capture_output=True)


@pytest.fixture(autouse=True)
def _cli_verbosity_reset():
    """A test that ran the CLI with -q in this process must not silence the next one's CliRunner output."""
    yield
    from stereopipe.cli import console

    console.set_level(console.NORMAL)
