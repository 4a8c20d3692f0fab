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
