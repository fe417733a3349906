"""Shared fixtures; the one way tests reach the real data (skipped with a reason when it is absent).

The real data is ``../shared/data`` next to the repository, or the folder ``STEREOPIPE_DATA`` names
(``STEREOPIPE_DATA=/nonexistent pytest`` checks that every test needing it skips cleanly).
"""

from __future__ import annotations

import os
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
