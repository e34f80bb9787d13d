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
from dataclasses import dataclass, field
from typing import Protocol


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


@dataclass
class RealtimeReport:
    """What the OS granted of the real-time options asked for (each: None = not asked)."""

    sched_fifo: bool | None = None
    cpu_affinity: bool | None = None
    memory_locked: bool | None = None
    gc_mode: str = "enabled"
    notes: list[str] = field(default_factory=list)


_MCL_CURRENT, _MCL_FUTURE = 1, 2


def apply_realtime(
    sched_fifo: bool, priority: int, cpu: int | None, lock_memory: bool, gc_mode: str
) -> RealtimeReport:
    """Ask for each option; a refusal becomes a note (the loop runs anyway, with a warning)."""
    report = RealtimeReport()
    if sched_fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            report.sched_fifo = True
        except (OSError, AttributeError) as exc:
            report.sched_fifo = False
            report.notes.append(f"SCHED_FIFO refused: {exc}")
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            report.cpu_affinity = True
        except (OSError, AttributeError, ValueError) as exc:
            report.cpu_affinity = False
            report.notes.append(f"CPU affinity {cpu} refused: {exc}")
    if lock_memory:
        report.memory_locked = _mlockall()
        if not report.memory_locked:
            report.notes.append(f"mlockall refused: {os.strerror(ctypes.get_errno())}")
    if gc_mode == "disabled":
        gc.collect()
        gc.disable()
    elif gc_mode == "frozen":
        # Move everything alive now out of the collector's view: later collections stay short.
        gc.collect()
        gc.freeze()
    report.gc_mode = gc_mode
    return report


def release_realtime(report: RealtimeReport) -> None:
    if report.gc_mode == "disabled":
        gc.enable()
    elif report.gc_mode == "frozen":
        gc.unfreeze()


def _mlockall() -> bool:
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    libc = ctypes.CDLL(name, use_errno=True)
    return libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0
