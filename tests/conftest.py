"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest

from tests.bridge_support import LinkPool


@pytest.fixture
def pool():
    """Links opened through it are closed after the test, pass or fail."""
    p = LinkPool()
    try:
        yield p
    finally:
        p.close_all()


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Tests marked `cluster` run last: a Dask cluster leaves threads in this process
    (its event loop, offload pools) that would take CPU from the real-time flights."""
    items.sort(key=lambda item: item.get_closest_marker("cluster") is not None)
