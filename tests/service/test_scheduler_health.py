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


def test_an_offline_rig_is_looked_at_again_soon_and_a_fault_is_not(tmp_path: Path, monkeypatch) -> None:
    answers = [(False, "not answering: valve_a", False), (True, "devices as configured", False),
               (False, "encoder: wrong identity", True)]
    checks: list[bool] = []

    def check(config_path: Path, sensors: bool = True) -> tuple[bool, str, bool]:
        checks.append(sensors)
        return answers[len(checks) - 1]

    monkeypatch.setattr(health, "check", check)
    _, sessions = open_store(f"sqlite:///{tmp_path / 'rig.db'}")
    settings = Settings(config_path=tmp_path / "config.yaml", data_dir=tmp_path, workdir=tmp_path)
    scheduler = Scheduler(settings, sessions, LiveHub())
    scheduler._health_if_due()
    assert not scheduler.online and checks == [True]
    scheduler._health_if_due()                      # not before the retry time
    assert checks == [True]
    scheduler.health_at -= settings.offline_retry_s + 1
    scheduler._health_if_due()                      # the device is back: online, the full check again
    assert scheduler.online and checks == [True, True]
    scheduler.health_at -= settings.offline_retry_s + 1
    scheduler._health_if_due()                      # online: the next one waits for the period
    assert checks == [True, True]
    scheduler.health_at -= settings.health_every_s
    scheduler._health_if_due()                      # a wrong identity: a fault, latched
    assert checks == [True, True, True]
    scheduler.health_at -= settings.offline_retry_s + 1
    scheduler._health_if_due()                      # a fault waits for an operator, not for the retry
    assert checks == [True, True, True]
