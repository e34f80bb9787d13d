"""One real run log for the trace tests of every module (it takes a lockstep run to make)."""

from __future__ import annotations

from pathlib import Path

import pytest

from logs.reader import Frames, read_run
from tests.traces.logged_run import logged_run


@pytest.fixture(scope="session")
def run_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("traces") / "run.mcap"
    logged_run(path)
    return path


@pytest.fixture(scope="session")
def frames(run_log: Path) -> Frames:
    return read_run(run_log).frames
