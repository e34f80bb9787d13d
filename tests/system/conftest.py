from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from tests.system.netns import NetNs, NetnsUnavailable, network_namespace, unavailable_reason


@contextmanager
def namespace_or_skip() -> Iterator[NetNs]:
    """A private network namespace (udp_multicast stays inside it); the test is skipped where it cannot be made."""
    reason = unavailable_reason()
    if reason:
        pytest.skip(reason)
    try:
        context = network_namespace()
        ns = context.__enter__()
    except NetnsUnavailable as error:
        pytest.skip(str(error))
    try:
        yield ns
    finally:
        context.__exit__(None, None, None)


@pytest.fixture
def netns() -> Iterator[NetNs]:
    with namespace_or_skip() as ns:
        yield ns
