"""The rig's state machine, the queue and the job runner's loop (one thread, normal priority).

    offline (bus or a device missing) -> idle (devices seen, valve disabled) -> busy (a job) -> idle
    fault: a trip, an e-stop or a failed health check; latched until an operator clears it
    leased: an operator holds the rig; only the holder's jobs start

Jobs that move the rig run one at a time, in the order priority (highest first) then submission
time; the others (simulate, a plan on the emulator or in simulation) run beside them, one at a time
too, in their own child process at nice 10 — except a plan with real-time cases on the emulator,
whose SCHED_FIFO loop and emulator would delay the rig's loop: it runs alone. State that matters is in the store before it is acted on, so a
service killed at any moment restarts knowing which job was running (it becomes `interrupted`, its
log recovered) and which were queued (they stay queued; nothing re-runs by itself).
"""

from __future__ import annotations

import asyncio
import datetime as dt
import hashlib
import json
import logging
import os
import selectors
import threading
import time
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from rig.service.live import LiveHub
from rig.service.runner import ChildJob, start_child, wait_gone
from rig.service.store import Artifact, Figure, Job, JobEvent, RigState, utcnow

log = logging.getLogger("rig.service")

ACTIVE = ("running", "awaiting_confirmation")
FINAL = ("succeeded", "failed", "error", "cancelled", "interrupted", "expired")
TICK_S = 0.05                      # the children's pipes are read at least this often
HOUSEKEEPING_S = 0.5               # leases, queue timeouts, limits, the next job: this often, or when woken
SAFE_ANSWER_TIMEOUT_S = 10.0
KILL_AFTER_S = 15.0                # a child that has not ended this long after its e-stop is killed
EVENTS_KEPT = 2000                 # per job: an overrun storm must not fill the database (the log has them all)


@dataclass
class Settings:
    config_path: Path
    data_dir: Path
    workdir: Path
    health_every_s: float = 300.0
    offline_retry_s: float = 10.0              # an offline rig (a device not answering) is looked at this often
    confirm_timeout_s: float = 300.0
    health_checks: bool = True
    workers: int = 0
    scheduler_address: str | None = None
    child_cpus: frozenset[int] | None = None   # the jobs' CPUs when the service's own are fewer


def _lease_live(holder: str | None, expires_at: dt.datetime | None) -> bool:
    return bool(holder and expires_at and expires_at > utcnow())


@dataclass(frozen=True)
class StoredFacts:
    """The rig's state as the database holds it: a latched fault, a lease, how many jobs wait."""

    fault: str | None
    lease_holder: str | None
    lease_expires_at: dt.datetime | None
    queued: int


class Scheduler:
    def __init__(self, settings: Settings, sessions: sessionmaker, hub: LiveHub) -> None:
        self.settings = settings
        self.sessions = sessions
        self.hub = hub
        self.rig_job: ChildJob | None = None
        self.side_job: ChildJob | None = None
        self.online = False            # the last health check saw the devices
        self.health_line = "not checked yet" if settings.health_checks else "no rig attached (rig serve --no-rig)"
        self.health_at: float | None = None
        self._health_due: str | None = "full"   # "full": bus scan and sensor check; "scan": the scan only
        self._offline = False          # the last check found a device missing (not a fault): look again soon
        self._lock = threading.RLock()
        self._events_lock = threading.Lock()
        self._wake = threading.Event()
        self._woken = True
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._selector = selectors.DefaultSelector()

    # ------------------------------------------------------------------ life

    def start(self) -> None:
        self.recover_after_restart()
        self._thread = threading.Thread(target=self._run, name="rig-scheduler", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Service shut down cleanly: running jobs take their e-stop path and are waited for."""
        self._stopping.set()
        self._wake.set()
        for child in self._children():
            child.estop("the service stopped")
        if self._thread is not None:
            self._thread.join(timeout=KILL_AFTER_S + 5)

    def wake(self) -> None:
        self._woken = True
        self._wake.set()

    def _children(self) -> list[ChildJob]:
        return [c for c in (self.rig_job, self.side_job) if c is not None]

    def _run(self) -> None:
        last = 0.0
        while True:
            try:
                self._poll(TICK_S)
                if self._stopping.is_set():
                    if not self._children():
                        return
                    continue
                if not self._woken and time.monotonic() - last < HOUSEKEEPING_S:
                    continue
                self._woken, last = False, time.monotonic()
                self._store_events()   # here, not per message: no database write races an e-stop's
                self._check_limits()
                self._expire_lease()
                self._expire_queued()
                self._health_if_due()
                self._start_next()
            except Exception:  # noqa: BLE001 - the scheduler must outlive a bug in one step
                log.exception("scheduler step failed")
                time.sleep(0.5)

    # --------------------------------------------------------- the rig's state

    def rig_state(self, session: Session) -> dict[str, Any]:
        return self.rig_state_from(self.stored_facts(session))

    def stored_facts(self, session: Session) -> StoredFacts:
        """What the rig's state takes from the database (a poll may reuse it until the next commit)."""
        row = self._rig_row(session)
        queued = session.scalar(select(func.count()).select_from(Job).where(Job.state == "queued")) or 0
        return StoredFacts(row.fault, row.lease_holder, row.lease_expires_at, queued)

    def rig_state_from(self, facts: StoredFacts) -> dict[str, Any]:
        """The rig's state: the stored facts with what this process holds (the jobs it runs, the last
        health check) and the clock (a lease ends at its time, not at a commit)."""
        lease = _lease_live(facts.lease_holder, facts.lease_expires_at)
        if facts.fault:
            state = "fault"
        elif self.rig_job is not None:
            state = "busy"
        elif lease:
            state = "leased"
        elif not self.online:
            state = "offline"
        else:
            state = "idle"
        running = self.rig_job.job_id if self.rig_job else None
        return {
            "state": state, "fault": facts.fault, "job": running,
            "side_job": self.side_job.job_id if self.side_job else None,
            "lease": {"holder": facts.lease_holder, "expires_at": _iso(facts.lease_expires_at)} if lease else None,
            "health": {"ok": self.online, "line": self.health_line,
                       "age_s": None if self.health_at is None else time.monotonic() - self.health_at},
            "config": str(self.settings.config_path),
            "queued": facts.queued,
        }

    @staticmethod
    def _rig_row(session: Session) -> RigState:
        row = session.get(RigState, 1)
        if row is None:
            row = RigState(id=1)
            session.add(row)
            try:
                session.commit()
            except IntegrityError:    # another thread made it first (a poll beside the scheduler's start)
                session.rollback()
                row = session.get(RigState, 1)
                assert row is not None
        return row

    @staticmethod
    def _live_lease(row: RigState) -> bool:
        return _lease_live(row.lease_holder, row.lease_expires_at)

    def latch_fault(self, reason: str) -> None:
        with self.sessions() as session:
            row = self._rig_row(session)
            if not row.fault:
                row.fault = reason[:2000]
                session.commit()

    def clear_fault(self) -> str | None:
        with self.sessions() as session:
            row = self._rig_row(session)
            was, row.fault = row.fault, None
            session.commit()
        self._health_due = "full"
        self.wake()
        return was

    # ------------------------------------------------------------------ leases

    def take_lease(self, holder: str, ttl_s: float) -> tuple[bool, dict[str, Any]]:
        with self._lock, self.sessions() as session:
            row = self._rig_row(session)
            if self._live_lease(row) and row.lease_holder != holder:
                return False, {"holder": row.lease_holder, "expires_at": _iso(row.lease_expires_at)}
            row.lease_holder = holder
            row.lease_expires_at = utcnow() + dt.timedelta(seconds=ttl_s)
            session.commit()
            return True, {"holder": holder, "expires_at": _iso(row.lease_expires_at), "ttl_s": ttl_s}

    def renew_lease(self, holder: str, ttl_s: float) -> tuple[bool, dict[str, Any] | None]:
        with self._lock, self.sessions() as session:
            row = self._rig_row(session)
            if not self._live_lease(row) or row.lease_holder != holder:
                return False, None
            row.lease_expires_at = utcnow() + dt.timedelta(seconds=ttl_s)
            session.commit()
            return True, {"holder": holder, "expires_at": _iso(row.lease_expires_at), "ttl_s": ttl_s}

    def end_lease(self, holder: str | None) -> bool:
        """holder None: whoever holds it (an admin). A job the holder has running goes on (it was asked for);
        a lease that expires instead stops it (nobody renewed: nobody is watching)."""
        with self._lock, self.sessions() as session:
            row = self._rig_row(session)
            if not self._live_lease(row) or (holder is not None and row.lease_holder != holder):
                return False
            self._release(session, row, "lease ended", stop_holders_job=False)
            return True

    def _release(self, session: Session, row: RigState, why: str, stop_holders_job: bool = True) -> None:
        holder = row.lease_holder
        row.lease_holder, row.lease_expires_at = None, None
        session.commit()
        child = self.rig_job
        if child is not None and holder is not None and stop_holders_job:
            job = session.get(Job, child.job_id)
            if job is not None and job.owner == holder:
                self.estop_job(child, f"{why}: valve safe")
        self.wake()

    def _expire_lease(self) -> None:
        with self._lock, self.sessions() as session:
            row = self._rig_row(session)
            if row.lease_holder and not self._live_lease(row):
                self._release(session, row, f"lease of {row.lease_holder} expired")

    # ------------------------------------------------------------ stop and ask

    def _stop(self, child: ChildJob, reason: str) -> None:
        """The signal first; its event is kept under the lock the child's `safe` is heard under, so the
        stored events still say the stop before the safe."""
        first = child.stop_reason is None
        event = {"type": "event", "level": "warning", "kind": "stop", "message": f"stop requested: {reason}"}
        with self._events_lock:
            child.estop(reason)
            if first:
                self._keep(child, event)
                self.hub.publish(child.job_id, event)

    def stop_job(self, child: ChildJob, reason: str) -> None:
        """E-stop one child (its signal); `until_safe` or `estop_job` waits for its word."""
        self._stop(child, reason)

    def estop_job(self, child: ChildJob, reason: str, timeout_s: float = SAFE_ANSWER_TIMEOUT_S) -> bool:
        """E-stop one child; True once it said the safe command is on the bus (or it has ended)."""
        self._stop(child, reason)
        return self._wait_safe(child, timeout_s)

    @staticmethod
    def _wait_safe(child: ChildJob, timeout_s: float = SAFE_ANSWER_TIMEOUT_S) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if child.safe.wait(0.005) or child.is_safe():
                return True
        return child.is_safe()

    @staticmethod
    async def until_safe(children: list[ChildJob], timeout_s: float = SAFE_ANSWER_TIMEOUT_S) -> bool:
        """On the API's event loop, without a thread: True once each child said its safe command is on
        the bus (or has ended). Looked at every millisecond: the word arrives about 1 ms after the signal."""
        deadline = time.monotonic() + timeout_s
        while not all(child.is_safe() for child in children):
            if time.monotonic() > deadline:
                return False
            await asyncio.sleep(0.001)
        return True

    def estop_all(self, reason: str) -> list[ChildJob]:
        """Every child signalled at once, nothing else on the path to the valves: the children signalled.
        The caller latches the fault while their valves go safe, and waits for their word (`until_safe`)."""
        children = self._children()
        for child in children:
            self._stop(child, reason)
        return children

    def child_of(self, job_id: int) -> ChildJob | None:
        return next((c for c in self._children() if c.job_id == job_id), None)

    # ------------------------------------------------------------------ reading

    def _register(self, child: ChildJob) -> None:
        self._selector.register(child.live_fd, selectors.EVENT_READ, (child, "live"))
        self._selector.register(child.control_fd, selectors.EVENT_READ, (child, "control"))

    def _poll(self, timeout_s: float) -> None:
        if not self._selector.get_map():
            self._wake.wait(timeout_s)
            self._wake.clear()
        else:
            for key, _ in self._selector.select(timeout_s):
                child, which = key.data
                for message in child.read(key.fd):
                    if message["type"] == "eof":
                        self._selector.unregister(key.fd)
                    elif which == "live":
                        self.hub.publish(child.job_id, message)
                        if message.get("type") == "event":
                            self._hear(child, message)
                    else:
                        self._on_control(child, message)
        for child in self._children():
            if child.process.poll() is not None and not self._open_fds(child):
                self._finish(child)

    def _open_fds(self, child: ChildJob) -> bool:
        registered = self._selector.get_map()
        return child.live_fd in registered or child.control_fd in registered

    def _on_control(self, child: ChildJob, message: dict[str, Any]) -> None:
        kind = message["type"]
        if kind == "safe":
            at = message.get("at")
            child.safe_at = float(at) if isinstance(at, (int, float)) else time.time()
            child.safe.set()
            self._note(child, "info", "safe", f"valve safe ({message.get('why', '')})")
        elif kind == "moving":   # a commissioning job's next motion: its valve will be enabled again
            child.safe.clear()
            child.safe_at = None
        elif kind == "log":
            child.log_path = message["path"]
            self._update(child.job_id, log_path=message["path"])
        elif kind == "question":
            child.question, child.asked_at = message["text"], time.monotonic()
            self._update(child.job_id, state="awaiting_confirmation", question=message["text"])
            self._publish_state(child.job_id, "awaiting_confirmation", question=message["text"])
        elif kind == "answered":
            self._update(child.job_id, state="running", question=None)
            self._publish_state(child.job_id, "running")
        elif kind == "report":   # a commissioning step completed: its report and calibration are on disk
            with self.sessions() as session:
                job = session.get(Job, child.job_id)
                if job is not None:
                    self.attach_artifacts(session, job, refresh={str(f) for f in message.get("files", [])})
                    session.commit()
            self._note(child, "info", "step", f"step {message.get('step', '?')} done: its tables and plots "
                                               "are in the report")
            self._publish_state(child.job_id, "running", report=str(message.get("step", "")))
        elif kind == "result":
            child.result = message

    def _note(self, child: ChildJob, level: str, kind: str, message: str) -> None:
        """An event of the service's own about a job: to its live stream and its stored events."""
        event = {"type": "event", "level": level, "kind": kind, "message": message}
        self.hub.publish(child.job_id, event)
        self._hear(child, event)

    def _hear(self, child: ChildJob, message: dict[str, Any], always: bool = False) -> None:
        with self._events_lock:
            self._keep(child, message, always)

    @staticmethod
    def _keep(child: ChildJob, message: dict[str, Any], always: bool = False) -> None:
        """An event kept for the store (under _events_lock), or counted as not kept past EVENTS_KEPT."""
        t_s = message.get("t_s")
        if not always and child.events_kept + len(child.events) >= EVENTS_KEPT:
            child.events_not_kept += 1
            return
        child.events.append({"at": utcnow(), "t_s": float(t_s) if isinstance(t_s, (int, float)) else None,
                             "level": str(message.get("level", "info"))[:10],
                             "kind": str(message.get("kind", ""))[:50],
                             "message": str(message.get("message", ""))[:1000]})

    def _store_events(self, only: ChildJob | None = None) -> None:
        """What the children said since the last call, in one transaction (not one per event)."""
        taken: list[tuple[int, list[dict[str, Any]]]] = []
        with self._events_lock:
            for child in [only] if only is not None else self._children():
                if child.events:
                    taken.append((child.job_id, child.events))
                    child.events_kept += len(child.events)
                    child.events = []
        if taken:
            with self.sessions() as session:
                session.add_all(JobEvent(job_id=job_id, **e) for job_id, events in taken for e in events)
                session.commit()

    def answer(self, job_id: int, yes: bool) -> bool:
        child = self.child_of(job_id)
        if child is None or child.question is None:
            return False
        child.answer(yes)
        return True

    # ------------------------------------------------------------------ limits

    def _check_limits(self) -> None:
        for child in self._children():
            with self.sessions() as session:
                job = session.get(Job, child.job_id)
                limit = job.max_duration_s if job else None
            if child.stop_reason is None and limit and time.monotonic() - child.started > limit:
                self._stop(child, f"max_duration_s {limit:g} s passed: e-stop")
            if (child.question is not None and child.asked_at is not None
                    and time.monotonic() - child.asked_at > self.settings.confirm_timeout_s):
                child.stop_reason = f"nobody confirmed within {self.settings.confirm_timeout_s:g} s"
                child.answer(False)
            if child.stop_reason and time.monotonic() - child.started > 0 and child.process.poll() is None:
                stopped_for = getattr(child, "_stopped_at", None)
                if stopped_for is None:
                    child._stopped_at = time.monotonic()   # type: ignore[attr-defined]
                elif time.monotonic() - stopped_for > KILL_AFTER_S:
                    child.kill()

    def _expire_queued(self) -> None:
        now = utcnow()
        with self.sessions() as session:
            rows = session.scalars(select(Job).where(Job.state == "queued", Job.queue_timeout_s.is_not(None)))
            for job in rows:
                if job.queue_timeout_s and (now - job.submitted_at).total_seconds() > job.queue_timeout_s:
                    job.state, job.ended_at = "expired", now
                    job.reason = f"not started within queue_timeout_s {job.queue_timeout_s:g} s"
            session.commit()

    # ------------------------------------------------------------------ health

    def _health_if_due(self) -> None:
        if self.rig_job is not None or not self.settings.health_checks:
            return
        need = "full" if self._check_scheduled() else self._health_due
        if need is None:
            return
        self._health_due = None
        from rig.service.health import check

        ok, line, fault = check(self.settings.config_path, sensors=need == "full")
        self.online, self.health_line, self.health_at = ok, line, time.monotonic()
        self._offline = not ok and not fault
        if not ok:
            log.warning("health check: %s", line)
        if fault:
            self.latch_fault(f"health check: {line}")

    def _check_scheduled(self) -> bool:
        """The periodic check; sooner while the rig is offline, so a device that comes back (a restart, a
        bus unplugged for a moment) lets the queue run without waiting for the next period."""
        if self.health_at is None:
            return False
        period = self.settings.health_every_s
        if self._offline:
            period = min(period, self.settings.offline_retry_s)
        return time.monotonic() - self.health_at > period

    # ------------------------------------------------------------------ starting

    def _start_next(self) -> None:
        with self._lock, self.sessions() as session:
            row = self._rig_row(session)
            queued = session.scalars(select(Job).where(Job.state == "queued")
                                     .order_by(Job.priority.desc(), Job.submitted_at, Job.id)).all()
            lease_holder = row.lease_holder if self._live_lease(row) else None
            realtime_waits = False        # a real-time side job ahead in the queue waits for the rig job
            for job in queued:
                side_realtime = self.side_job is not None and self.side_job.realtime
                if job.moves_rig:
                    if self.rig_job is not None or row.fault or self._health_due or realtime_waits or side_realtime:
                        continue
                    if not self.online:
                        continue
                    if lease_holder is not None and job.owner != lease_holder:
                        continue
                    self.rig_job = self._launch(session, job)
                elif self.side_job is None:
                    if job.request.get("_realtime") and self.rig_job is not None:
                        realtime_waits = True     # it is ahead: the rig jobs behind it wait for it
                        continue
                    self.side_job = self._launch(session, job)

    def _launch(self, session: Session, job: Job) -> ChildJob:
        job_dir = self.job_dir(job.id)
        job_dir.mkdir(parents=True, exist_ok=True)
        spec = {"job_id": job.id, "kind": job.kind, "request": job.request, "moves_rig": job.moves_rig,
                "overrides": job.request.get("_overrides", []), "cases": job.request.get("_cases", []),
                "workers": self.settings.workers, "scheduler": self.settings.scheduler_address}
        (job_dir / "config.yaml").write_text(job.config_yaml)
        if job.request.get("_plan_text"):
            (job_dir / "plan.yaml").write_text(job.request["_plan_text"])
        (job_dir / "spec.json").write_text(json.dumps(spec))
        child = start_child(job.id, job.kind, job.moves_rig, job_dir, self.settings.workdir,
                            set(self.settings.child_cpus) if self.settings.child_cpus else None)
        child.realtime = job.moves_rig or bool(job.request.get("_realtime"))
        child.owner = job.owner
        job.state, job.started_at, job.child_pid = "running", utcnow(), child.pid
        session.commit()
        self._register(child)
        self._publish_state(job.id, "running")
        return child

    def job_dir(self, job_id: int) -> Path:
        return self.settings.data_dir / "jobs" / str(job_id)

    # ------------------------------------------------------------------ ending

    def _finish(self, child: ChildJob) -> None:
        child.close()
        finished_rig_job = child is self.rig_job
        if child is self.side_job:
            self.side_job = None
        result = child.result or {}
        code = child.process.returncode
        fallback = code if code is not None and code >= 0 else 3
        given = result.get("exit_code")
        exit_code = given if isinstance(given, int) else fallback
        reason: str | None
        if child.stop_reason:
            state, reason = "cancelled", child.stop_reason
        elif child.result is None:
            state, reason = "error", f"the job's process ended without a result (exit status {code})"
        else:
            state = {0: "succeeded", 1: "failed"}.get(exit_code, "error")
            reason = None if state == "succeeded" else (result.get("trip") or _last_line(self.job_dir(child.job_id)))
        if finished_rig_job:
            self.rig_job = None
            self._health_due = self._health_after(state, child)
        summary = result.get("summary")
        self._keep_last_events(child, state, reason)
        with self.sessions() as session:
            job = session.get(Job, child.job_id)
            if job is None:
                return
            job.state, job.ended_at, job.exit_code = state, utcnow(), exit_code
            job.reason, job.trip, job.summary = (reason or "")[:2000] or None, result.get("trip"), summary
            job.verdicts, job.question, job.child_pid = result.get("verdicts"), None, None
            self._keep_figures(session, job)
            self.attach_artifacts(session, job)
            session.commit()
            trip = result.get("trip")
            if job.moves_rig and trip and not child.stop_reason and job.kind != "test":
                self.latch_fault(f"job {job.id}: {trip}")
        self._publish_state(child.job_id, state, final=True, reason=reason, exit_code=exit_code)
        self.hub.forget(child.job_id)
        self.wake()

    def _health_after(self, state: str, child: ChildJob) -> str:
        """Between rig jobs the devices are seen again before the next starts. A job that ended as asked
        (done, or stopped with its safe command confirmed) has just shown every device answering: a bus
        scan suffices. After anything else the sensors are judged again too."""
        clean = state == "succeeded" or (state == "cancelled" and child.safe.is_set())
        return "full" if self._health_due == "full" or not clean else "scan"

    def _keep_last_events(self, child: ChildJob, state: str, reason: str | None) -> None:
        with self._events_lock:
            if child.events_not_kept:
                child.events.append({"at": utcnow(), "t_s": None, "level": "warning", "kind": "events.not_kept",
                                     "message": f"{child.events_not_kept} more events not kept here (the job's log "
                                                "has them all)"})
        level = "info" if state == "succeeded" else "error"
        self._hear(child, {"level": level, "kind": "end", "message": f"{state}" + (f": {reason}" if reason else "")},
                   always=True)
        self._store_events(child)

    def _publish_state(self, job_id: int, state: str, **extra: Any) -> None:
        self.hub.publish(job_id, {"type": "state", "state": state, "job": job_id, **extra})

    def _update(self, job_id: int, **values: Any) -> None:
        with self.sessions() as session:
            job = session.get(Job, job_id)
            if job is not None:
                for key, value in values.items():
                    setattr(job, key, value)
                session.commit()

    @staticmethod
    def _keep_figures(session: Session, job: Job) -> None:
        at = job.ended_at or utcnow()
        rows: list[tuple[str, dict]] = []
        if job.kind == "test":
            rows = [(v["case"], v.get("figures") or {}) for v in job.verdicts or []]
        elif isinstance(job.summary, dict):
            rows = [("", job.summary)]
        for case, figures in rows:
            for key, value in figures.items():
                if isinstance(value, (int, float)) and not isinstance(value, bool) and value == value:
                    session.add(Figure(job_id=job.id, kind=job.kind, case=case, key=key, value=float(value), at=at))

    def attach_artifacts(self, session: Session, job: Job, refresh: Collection[str] | None = None) -> None:
        """Every file the job left in its folder (logs, JUnit, report, calibration), with size and SHA-256;
        refresh: files the job rewrote since they were attached (a commissioning report step by step);
        None: every one attached before (the job has ended: what is on disk now is what it left)."""
        job_dir = self.job_dir(job.id)
        known = {a.name: a for a in session.scalars(select(Artifact).where(Artifact.job_id == job.id))}
        for path in sorted(p for p in job_dir.rglob("*") if p.is_file() and p.name != "spec.json"):
            name = path.relative_to(job_dir).as_posix()
            row = known.get(name)
            if row is None:
                session.add(Artifact(job_id=job.id, name=name, path=path.relative_to(self.settings.data_dir).as_posix(),
                                     size=path.stat().st_size, sha256=_sha256(path)))
            elif refresh is None or name in refresh:
                row.size, row.sha256 = path.stat().st_size, _sha256(path)

    # ------------------------------------------------------------------ restart

    def recover_after_restart(self) -> None:
        """A job the last service left running: `interrupted`, its log recovered; nothing re-runs."""
        from logs.mcap_scan import LogError
        from logs.recover import recover

        with self.sessions() as session:
            for job in session.scalars(select(Job).where(Job.state.in_(ACTIVE))).all():
                if job.child_pid:
                    wait_gone(job.child_pid, 20.0)   # its e-stop path (PR_SET_PDEATHSIG) closes the log
                reason = "interrupted: the service stopped while the job ran (valve safe by its heartbeat consumer)"
                if job.log_path and Path(job.log_path).exists():
                    source = Path(job.log_path)
                    target = source.with_name(source.stem + "-recovered.mcap")
                    try:
                        result = recover(source, target)
                        reason += f"; log recovered: {result.line()}"
                    except (LogError, OSError) as exc:
                        reason += f"; log not recoverable: {exc}"
                job.state, job.ended_at, job.reason, job.child_pid, job.question = (
                    "interrupted", utcnow(), reason[:2000], None, None)
                job.exit_code = job.exit_code if job.exit_code is not None else 3
                self.attach_artifacts(session, job)
                self._health_due = "full"   # the next rig job starts only after the devices were seen again
            session.commit()


def stop_timing(child: ChildJob) -> dict[str, Any]:
    """Where an e-stop's time went (unix seconds): the signal sent, the child's word that the valve is safe."""
    return {"job": child.job_id, "signalled_at": child.signalled_at, "safe_at": child.safe_at}


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _last_line(job_dir: Path) -> str | None:
    try:
        with (job_dir / "output.txt").open("rb") as stream:
            stream.seek(max(0, os.path.getsize(job_dir / "output.txt") - 4000))
            lines = [line for line in stream.read().decode(errors="replace").splitlines() if line.strip()]
        return lines[-1][:500] if lines else None
    except OSError:
        return None


def _iso(value: dt.datetime | None) -> str | None:
    return None if value is None else value.replace(tzinfo=dt.UTC).isoformat()


__all__ = ["Scheduler", "Settings", "FINAL", "ACTIVE", "stop_timing"]
