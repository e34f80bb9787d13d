"""Whether this machine gives a 1 kHz loop real time now, measured for the tests marked `realtime`.

A VM's hypervisor sometimes takes its vCPUs away for milliseconds at a time, for minutes on end: measured
on this project's 2-CPU VM, 6 % of 1 ms wake-ups at SCHED_FIFO came more than 1 ms late and 10-14 % of
the CPU time was stolen, where at other times none came late and nothing was stolen. A real-time
verdict taken then is the machine's, not the code's. So a `realtime` test is skipped, saying what was
measured, when the machine is so before it starts (after waiting for it to recover, within a budget for
the whole session), and a failure of one is turned into such a skip only when the machine is so right
after it (measured with the test's processes gone: the CPU stolen while a test loads both vCPUs is the
host's answer to that load, said but no excuse). Lockstep tests are never marked: their
verdicts follow model time, whatever the machine does.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass

from rig.clock import cpu_ticks, stolen_fraction

LATE_S = 1e-3                 # a wake-up this late skips a 1 kHz cycle
MAX_LATE_FRACTION = 0.02      # more than 2 % of them: the loop cannot hold its period
MAX_STEAL_FRACTION = 0.05     # the hypervisor took more than 5 % of the CPU time
PROBE_S = 1.0
WAIT_PER_TEST_S = 60.0        # how long one test waits for the machine to recover
WAIT_PER_SESSION_S = 240.0    # and all of them together: then each probes once
_waited_s = 0.0

_PROBE = r"""
import json, os, sys, time
period, seconds = 1e-3, float(sys.argv[1])
try:
    os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})   # where the loop runs (loop.realtime.cpu: auto)
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
except (OSError, AttributeError):
    pass
late, n = [], int(seconds / period)
next_t = time.monotonic() + period
for _ in range(n):
    delay = next_t - time.monotonic()
    if delay > 0:
        time.sleep(delay)
    now = time.monotonic()
    late.append(now - next_t)
    next_t += period
    while next_t < now:
        next_t += period
late.sort()
print(json.dumps({"late_fraction": sum(x > 1e-3 for x in late) / len(late), "p99_s": late[int(0.99 * len(late))]}))
"""


def cpu_times() -> tuple[int, int]:
    """(stolen, total) clock ticks of all CPUs so far (the rig's own measure, in its run summary)."""
    return cpu_ticks()


def stolen_since(before: tuple[int, int]) -> float:
    return stolen_fraction(before) or 0.0


@dataclass(frozen=True)
class Probe:
    late_fraction: float
    p99_s: float
    steal_fraction: float

    @property
    def real_time(self) -> bool:
        return self.late_fraction <= MAX_LATE_FRACTION and self.steal_fraction <= MAX_STEAL_FRACTION

    def line(self) -> str:
        return (f"{self.late_fraction:.1%} of 1 ms wake-ups more than 1 ms late (p99 {self.p99_s * 1e3:.2f} ms), "
                f"{self.steal_fraction:.1%} of the CPU stolen by the hypervisor, over {PROBE_S:g} s")


def probe() -> Probe:
    before = cpu_times()
    done = subprocess.run([sys.executable, "-c", _PROBE, str(PROBE_S)], capture_output=True, text=True, timeout=60)
    steal = stolen_since(before)
    try:
        measured = json.loads(done.stdout)
    except json.JSONDecodeError:
        return Probe(0.0, 0.0, steal)   # cannot measure: judge by the steal alone
    return Probe(float(measured["late_fraction"]), float(measured["p99_s"]), steal)


def wait_for_real_time() -> str | None:
    """None once the machine gives real time; else why not, measured (the test is then skipped)."""
    global _waited_s
    started = time.monotonic()
    measured = probe()
    while not measured.real_time and _waited_s + (time.monotonic() - started) < WAIT_PER_SESSION_S \
            and time.monotonic() - started < WAIT_PER_TEST_S:
        time.sleep(5.0)
        measured = probe()
    _waited_s += time.monotonic() - started
    if measured.real_time:
        return None
    return f"this machine cannot hold a 1 kHz loop now: {measured.line()} (waited {time.monotonic() - started:.0f} s)"


def excuse_for_failure(stolen_during_test: float) -> str | None:
    """Why a realtime test's failure is the machine's (the test is then skipped), or None: it stands.

    Judged by the machine right after the test, its processes gone: what was stolen while the test ran
    is said but excuses nothing (on an oversubscribed host a test that loads both vCPUs is always robbed
    of some, so it would excuse every failure of such a test)."""
    if os.environ.get("RIG_REALTIME_GATE") == "off":
        return None
    after = probe()
    if not after.real_time:
        return f"right after it, {after.line()}; {stolen_during_test:.1%} stolen while it ran"
    return None
