"""Clocks for the loop: a simulated one (as fast as the CPU allows) and the wall clock.

The loop only ever asks "what time is it" and "wake me at this absolute time",
so `rig simulate` and `rig run` share every line of the loop itself.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Literal, Protocol


class Clock(Protocol):
    def now(self) -> float: ...

    def wait_until(self, deadline_s: float) -> float:
        """Block until deadline_s (absolute, this clock's time base); return the time woken."""
        ...


class SimulatedClock:
    """Time jumps straight to each deadline: a run is as fast as its computation."""

    def __init__(self) -> None:
        self._t = 0.0

    def now(self) -> float:
        return self._t

    def wait_until(self, deadline_s: float) -> float:
        if deadline_s > self._t:
            self._t = deadline_s
        return self._t


class WallClock:
    """Absolute-deadline sleep, then a short spin: sleep wakes late by ~50-400 us, the spin does not.

    spin_s is how long before the deadline the sleep ends; 0 means plain sleep.
    Never spin a whole period: under SCHED_FIFO the kernel's RT throttle would
    take 50 ms of every second from the process.
    """

    def __init__(self, spin_s: float = 2.0e-4) -> None:
        self.spin_s = spin_s
        self._perf = time.perf_counter

    def now(self) -> float:
        return self._perf()

    def wait_until(self, deadline_s: float) -> float:
        perf = self._perf
        remaining = deadline_s - perf() - self.spin_s
        if remaining > 0:
            time.sleep(remaining)
        now = perf()
        while now < deadline_s:
            now = perf()
        return now


Role = Literal["loop", "emulator"]


@dataclass(frozen=True)
class RealtimeRequest:
    """The real-time options one process asks for; None / False: not asked."""

    priority: int | None = None        # SCHED_FIFO priority
    cpu: int | None = None             # the one CPU to run on
    cpu_rule: str = ""                 # how that CPU was chosen, for the report
    lock_memory: bool = False
    gc_mode: str = "enabled"

    def describe(self) -> str:
        asked = []
        if self.priority is not None:
            asked.append(f"SCHED_FIFO {self.priority}")
        if self.cpu is not None:
            asked.append(f"CPU {self.cpu}" + (f" ({self.cpu_rule})" if self.cpu_rule else ""))
        if self.lock_memory:
            asked.append("locked memory")
        asked.append(f"gc {self.gc_mode}")
        if self.cpu is None and self.cpu_rule:
            asked.append(f"no scheduling ({self.cpu_rule})")
        return ", ".join(asked)


def auto_cpu(role: Role, allowed: set[int]) -> int | None:
    """The CPU `auto` picks: with two CPUs or more the emulator takes the first, the loop the last.

    Two processes started apart agree without talking to each other, and on a 2-CPU machine the
    log writer (SCHED_OTHER, nice 10) and everything else fill both CPUs' idle time: a SCHED_FIFO
    process preempts them the moment it wakes. One CPU: no pinning (both would share it anyway).
    """
    if len(allowed) < 2:
        return None
    return max(allowed) if role == "loop" else min(allowed)


def realtime_request(settings: RealtimeSettings, role: Role, allowed: set[int] | None = None,
                     lockstep: bool = False) -> RealtimeRequest:
    """What `rig run` (role loop) or `rig emulate` (role emulator) asks for under loop.realtime.

    Lockstep asks for no scheduling at all: it runs as fast as both sides compute, never sleeps
    a period, and at SCHED_FIFO would hold its CPU (and starve every real-time process there).
    """
    if not settings.enabled:
        return RealtimeRequest(gc_mode="enabled")
    if lockstep:
        return RealtimeRequest(cpu_rule="lockstep: timing does not matter", gc_mode=settings.gc)
    allowed = set(os.sched_getaffinity(0)) if allowed is None else allowed
    priority = settings.priority if role == "loop" else settings.emulator_priority
    choice = settings.cpu if role == "loop" else settings.emulator_cpu
    cpu, rule = None, ""
    if choice == "auto":
        cpu = auto_cpu(role, allowed)
        rule = f"auto: {'last' if role == 'loop' else 'first'} of {len(allowed)}" if cpu is not None else ""
    elif choice is not None:
        cpu, rule = int(choice), "configured"
    return RealtimeRequest(priority=priority if settings.sched_fifo else None, cpu=cpu, cpu_rule=rule,
                           lock_memory=settings.lock_memory, gc_mode=settings.gc)


class RealtimeSettings(Protocol):
    """loop.realtime of the config (rig.config.Realtime), read only."""

    @property
    def enabled(self) -> bool: ...
    @property
    def sched_fifo(self) -> bool: ...
    @property
    def priority(self) -> int: ...
    @property
    def emulator_priority(self) -> int: ...
    @property
    def cpu(self) -> int | str | None: ...
    @property
    def emulator_cpu(self) -> int | str | None: ...
    @property
    def lock_memory(self) -> bool: ...
    @property
    def gc(self) -> str: ...


@dataclass
class RealtimeReport:
    """What the OS granted of the real-time options asked for (each: None = not asked)."""

    sched_fifo: bool | None = None
    cpu_affinity: bool | None = None
    memory_locked: bool | None = None
    gc_mode: str = "enabled"
    notes: list[str] = field(default_factory=list)     # one line per refused option
    request: RealtimeRequest = field(default_factory=RealtimeRequest)
    _previous_policy: tuple[int, int] | None = None
    _previous_cpus: set[int] | None = None

    def granted(self) -> str:
        """What the process runs with, in the words of RealtimeRequest.describe."""
        r = self.request
        got = []
        if self.sched_fifo:
            got.append(f"SCHED_FIFO {r.priority}")
        if self.cpu_affinity:
            got.append(f"CPU {r.cpu}")
        if self.memory_locked:
            got.append("locked memory")
        got.append(f"gc {self.gc_mode}")
        refused = [name for name, ok in (("SCHED_FIFO", self.sched_fifo), ("CPU affinity", self.cpu_affinity),
                                         ("locked memory", self.memory_locked)) if ok is False]
        return ", ".join(got) + (f"; REFUSED: {', '.join(refused)}" if refused else "")

    def summary(self) -> dict[str, object]:
        """The run summary's view: asked and granted in words, and each option as a flag."""
        return {"asked": self.request.describe(), "granted": self.granted(), "sched_fifo": self.sched_fifo,
                "priority": self.request.priority, "cpu": self.request.cpu, "cpu_affinity": self.cpu_affinity,
                "memory_locked": self.memory_locked, "gc": self.gc_mode}


_MCL_CURRENT, _MCL_FUTURE = 1, 2


def apply_realtime(
    sched_fifo: bool | RealtimeRequest, priority: int = 50, cpu: int | None = None, lock_memory: bool = False,
    gc_mode: str = "enabled",
) -> RealtimeReport:
    """Ask for each option; a refusal becomes one note (the process runs on, with a warning).

    Takes a RealtimeRequest (or the options one by one, as before). release_realtime undoes it all.
    """
    request = sched_fifo if isinstance(sched_fifo, RealtimeRequest) else RealtimeRequest(
        priority=priority if sched_fifo else None, cpu=cpu, lock_memory=lock_memory, gc_mode=gc_mode)
    report = RealtimeReport(request=request)
    if request.priority is not None:
        try:
            report._previous_policy = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(request.priority))
            report.sched_fifo = True
        except (OSError, AttributeError) as exc:
            report.sched_fifo = False
            report.notes.append(f"real time: SCHED_FIFO {request.priority} refused ({_why(exc)}); "
                                f"running at normal priority")
    if request.cpu is not None:
        try:
            report._previous_cpus = set(os.sched_getaffinity(0))
            os.sched_setaffinity(0, {request.cpu})
            report.cpu_affinity = True
        except (OSError, AttributeError, ValueError) as exc:
            report.cpu_affinity = False
            report.notes.append(f"real time: CPU {request.cpu} refused ({_why(exc)}); running on any CPU")
    if request.lock_memory:
        report.memory_locked = _mlockall()
        if not report.memory_locked:
            report.notes.append(f"real time: locking memory refused ({os.strerror(ctypes.get_errno())}); "
                                f"page faults may delay cycles")
    if request.gc_mode == "disabled":
        gc.collect()
        gc.disable()
    elif request.gc_mode == "frozen":
        # Move everything alive now out of the collector's view: later collections stay short.
        gc.collect()
        gc.freeze()
    report.gc_mode = request.gc_mode
    return report


def settle_gc(report: RealtimeReport) -> None:
    """After warm-up work done under apply_realtime: its garbage collected now, and (frozen) what it left
    alive moved out of the collector's view too, so the first collections of the real work stay short."""
    gc.collect()
    if report.gc_mode == "frozen":
        gc.freeze()


def release_realtime(report: RealtimeReport) -> None:
    """Back to how the process ran before apply_realtime (a library caller's process goes on)."""
    if report.gc_mode == "disabled":
        gc.enable()
    elif report.gc_mode == "frozen":
        gc.unfreeze()
    if report.memory_locked:
        _libc_call("munlockall")
    if report.cpu_affinity and report._previous_cpus:
        _quietly(lambda: os.sched_setaffinity(0, report._previous_cpus))
    if report.sched_fifo and report._previous_policy is not None:
        policy, priority = report._previous_policy
        _quietly(lambda: os.sched_setscheduler(0, policy, os.sched_param(priority)))


@contextmanager
def outside_realtime(report: RealtimeReport) -> Iterator[None]:
    """Work that is no cycle (a report's plots between commissioning steps) at the scheduling policy the
    process had before apply_realtime: seconds of plotting at SCHED_FIFO would hold the loop's CPU into
    the kernel's RT throttle. CPU and locked memory stay; SCHED_FIFO comes back after."""
    if not report.sched_fifo or report._previous_policy is None or report.request.priority is None:
        yield
        return
    policy, priority = report._previous_policy
    fifo = report.request.priority
    _quietly(lambda: os.sched_setscheduler(0, policy, os.sched_param(priority)))
    try:
        yield
    finally:
        _quietly(lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo)))


def _why(exc: BaseException) -> str:
    return exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)


def _quietly(action) -> None:
    try:
        action()
    except (OSError, AttributeError, ValueError):
        pass


def _libc_call(name: str, *args: int) -> bool:
    library = ctypes.util.find_library("c")
    if library is None:
        return False
    return getattr(ctypes.CDLL(library, use_errno=True), name)(*args) == 0


def _mlockall() -> bool:
    return _libc_call("mlockall", _MCL_CURRENT | _MCL_FUTURE)


def cpu_ticks() -> tuple[int, int]:
    """(stolen, total) clock ticks of all CPUs so far, from /proc/stat ((0, 0) where there is none).

    Stolen: time the hypervisor gave this VM's vCPUs to someone else. A loop late on a VM whose CPU was
    stolen is late for the machine's reason, which the run's summary says beside its lateness."""
    try:
        with open("/proc/stat") as stat:
            fields = [int(v) for v in stat.readline().split()[1:9]]   # user .. steal (guest is in user)
    except (OSError, ValueError):
        return 0, 0
    return (fields[7] if len(fields) > 7 else 0), sum(fields)


def stolen_fraction(since: tuple[int, int]) -> float | None:
    """The share of CPU time stolen since `since` (cpu_ticks()); None when nothing could be measured."""
    stolen, total = cpu_ticks()
    return (stolen - since[0]) / (total - since[1]) if total > since[1] else None
