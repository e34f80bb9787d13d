from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.service.server import ROOT, Service, start_service


@pytest.fixture
def service(tmp_path: Path) -> Iterator[Service]:
    """`rig serve configs/paper.yaml --no-rig` (no bus is opened): simulation jobs run, rig jobs wait."""
    running = start_service(tmp_path / "data", ROOT / "configs" / "paper.yaml")
    try:
        yield running
    finally:
        running.stop()


from tests.system.conftest import netns  # noqa: E402,F401  (the system tests' private network namespace)
