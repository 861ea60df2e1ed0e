"""Fixtures shared by the tests; the helpers themselves are in ``sitl_helpers``."""

from __future__ import annotations

import pytest

from sitl_helpers import free_port_pair


@pytest.fixture
def port() -> int:
    """A base port P with P and P+1 free, so no two tests share a Zenoh endpoint."""
    return free_port_pair()
