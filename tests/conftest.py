"""Shared fixtures: paths to the real data in ../shared/data (skipped with a reason when absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = (REPO / ".." / "shared" / "data").resolve()
EXAMPLE = REPO / "examples" / "teddy"


def data_path(*parts: str) -> Path:
    """A path under ../shared/data, or skip the test if that data is not on this machine."""
    p = DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"real data not available: {p} (expected ../shared/data next to the repository)")
    return p


@pytest.fixture
def shared_data() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"real data folder not available: {DATA}")
    return DATA


@pytest.fixture
def one_thread():
    """One torch intra-op thread for tests of tiny tensors (two threads on a shared 2-core machine stall on
    every op); restored afterwards. Use with ``pytestmark = pytest.mark.usefixtures("one_thread")``."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
