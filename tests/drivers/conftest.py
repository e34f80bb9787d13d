from __future__ import annotations

import itertools
import os

import pytest

from drivers.protocol import CanProtocol

_channel_numbers = itertools.count()


@pytest.fixture(scope="session")
def protocol() -> CanProtocol:
    return CanProtocol()


@pytest.fixture
def virtual_channel(request: pytest.FixtureRequest) -> str:
    """A virtual-bus channel name no other test shares."""
    return f"drivers-{os.getpid()}-{next(_channel_numbers)}-{request.node.name}"
