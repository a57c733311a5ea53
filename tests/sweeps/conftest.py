"""The backends the sweep tests run on: the local pool (what a sweep on this machine uses)."""

from collections.abc import Iterator

import pytest

from snake_hil.sweeps.local_pool import LocalPool


@pytest.fixture
def pool() -> Iterator[LocalPool]:
    """Two worker processes on this machine, stopped at the end of the test."""
    with LocalPool(workers=2) as backend:
        yield backend
