"""Which health check the scheduler runs before the next rig job: the full one (bus scan and the sensors
judged) or the bus scan alone after a job that ended as asked. No child processes: the checks are recorded."""

from __future__ import annotations

import threading
from pathlib import Path
from types import SimpleNamespace

import pytest

from rig.service import health
from rig.service.live import LiveHub
from rig.service.scheduler import Scheduler, Settings
from rig.service.store import open_store


@pytest.fixture
def scheduler(tmp_path: Path, monkeypatch) -> tuple[Scheduler, list[bool]]:
    checks: list[bool] = []

    def check(config_path: Path, sensors: bool = True) -> tuple[bool, str, bool]:
        checks.append(sensors)
        return True, "devices as configured", False

    monkeypatch.setattr(health, "check", check)
    _, sessions = open_store(f"sqlite:///{tmp_path / 'rig.db'}")
    settings = Settings(config_path=tmp_path / "config.yaml", data_dir=tmp_path, workdir=tmp_path)
    return Scheduler(settings, sessions, LiveHub()), checks


def ended(scheduler: Scheduler, state: str, safe: bool) -> None:
    child = SimpleNamespace(safe=threading.Event())
    if safe:
        child.safe.set()
    scheduler._health_due = scheduler._health_after(state, child)   # type: ignore[arg-type]


def test_the_first_check_is_full_then_none_until_a_job_ends(scheduler) -> None:
    scheduler, checks = scheduler
    scheduler._health_if_due()
    scheduler._health_if_due()
    assert checks == [True]


@pytest.mark.parametrize(("state", "safe", "sensors"), [
    ("succeeded", True, False), ("cancelled", True, False),      # ended as asked: the scan suffices
    ("cancelled", False, True), ("failed", True, True), ("error", False, True), ("interrupted", False, True),
])
def test_after_a_rig_job_the_check_is_full_unless_it_ended_as_asked(scheduler, state, safe, sensors) -> None:
    scheduler, checks = scheduler
    scheduler._health_if_due()
    ended(scheduler, state, safe)
    scheduler._health_if_due()
    assert checks == [True, sensors]


def test_a_cleared_fault_and_the_schedule_bring_the_full_check_back(scheduler) -> None:
    scheduler, checks = scheduler
    scheduler._health_if_due()
    ended(scheduler, "succeeded", True)
    scheduler.clear_fault()
    ended(scheduler, "succeeded", True)        # a full check still owed is not downgraded by a clean job
    scheduler._health_if_due()
    assert checks == [True, True]
    scheduler.health_at = scheduler.health_at - scheduler.settings.health_every_s - 1
    scheduler._health_if_due()
    assert checks == [True, True, True]
