"""Which queued job the scheduler starts, with the children's launch recorded instead of run: rig jobs one
at a time, side jobs beside them, and a plan with real-time cases on the emulator never beside a rig job."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from rig.service.live import LiveHub
from rig.service.scheduler import Scheduler, Settings
from rig.service.store import Job, open_store


@pytest.fixture
def scheduler(tmp_path: Path, monkeypatch) -> Scheduler:
    _, sessions = open_store(f"sqlite:///{tmp_path / 'rig.db'}")
    scheduler = Scheduler(Settings(config_path=tmp_path / "c.yaml", data_dir=tmp_path, workdir=tmp_path), sessions,
                          LiveHub())
    scheduler.online, scheduler._health_due = True, None

    def launch(session, job: Job) -> SimpleNamespace:
        job.state = "running"
        session.commit()
        return SimpleNamespace(job_id=job.id, realtime=job.moves_rig or bool(job.request.get("_realtime")))

    monkeypatch.setattr(scheduler, "_launch", launch)
    return scheduler


def queue(scheduler: Scheduler, *kinds: str) -> list[int]:
    """run: moves the rig; rt: a plan with real-time cases on the emulator; sim: a simulation."""
    ids = []
    with scheduler.sessions() as session:
        for kind in kinds:
            job = Job(kind="run" if kind == "run" else "test", state="queued", moves_rig=kind == "run", owner="ann",
                      request={"_realtime": kind == "rt"})
            session.add(job)
            session.commit()
            ids.append(job.id)
    return ids


def running(scheduler: Scheduler) -> tuple[int | None, int | None]:
    return tuple(c.job_id if c is not None else None for c in (scheduler.rig_job, scheduler.side_job))


def test_a_rig_job_and_a_simulation_run_side_by_side(scheduler) -> None:
    run, sim = queue(scheduler, "run", "sim")
    scheduler._start_next()
    assert running(scheduler) == (run, sim)


def test_a_real_time_plan_waits_for_the_rig_job_and_a_simulation_overtakes_it(scheduler) -> None:
    run, rt, sim = queue(scheduler, "run", "rt", "sim")
    scheduler._start_next()
    assert running(scheduler) == (run, sim)
    scheduler.rig_job = scheduler.side_job = None
    scheduler._start_next()
    assert running(scheduler) == (None, rt)


def test_a_rig_job_waits_for_a_real_time_plan_ahead_of_it(scheduler) -> None:
    rt, run = queue(scheduler, "rt", "run")
    scheduler._start_next()
    assert running(scheduler) == (None, rt)
    scheduler._start_next()
    assert running(scheduler) == (None, rt)          # still running: the rig job waits
    scheduler.side_job = None
    scheduler._start_next()
    assert running(scheduler) == (run, None)


def test_rig_jobs_behind_a_waiting_real_time_plan_wait_too(scheduler) -> None:
    first, rt, second = queue(scheduler, "run", "rt", "run")
    scheduler._start_next()
    scheduler.rig_job = None                         # the first rig job ended
    scheduler._start_next()
    assert running(scheduler) == (None, rt)          # the plan goes first: it was queued before the second
    scheduler.side_job = None
    scheduler._start_next()
    assert running(scheduler) == (second, None)
