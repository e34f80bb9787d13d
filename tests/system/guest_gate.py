"""The UML guest's own gate for the SocketCAN tests that run a loop in it (tests/system/*_vcan*).

The guest is one CPU whose system calls cost ~30x the host's (../shared/tools/uml-vcan/README.md); on a
host whose hypervisor takes a large share of the CPU it also stalls for most of a second (a CI trial:
encoder frames 618-742 ms old, 498 SYNCs the emulator skipped, with 38-45 % of the host's CPU stolen). No
loop keeps its devices fresh then, and a failure would say nothing about the SocketCAN path. Inside the
guest the hypervisor's steal cannot be seen, so the gate times the guest itself: sleeps of one loop
period for PROBE_S; a stall over MAX_STALL_S, or the probe stretched past MAX_STRETCH, skips the test with
the figures (loudly, as the host's real-time gate does). A guest in its usual shape (stalls of 5-20 ms,
now and then ~200 ms) passes and the test judges the path.
"""

from __future__ import annotations

import time

import pytest

PROBE_S = 2.0
MAX_STALL_S = 0.3       # the vcan rig test allows 0.5 s of staleness (safety.stale_cycles 125 at 4 ms)
MAX_STRETCH = 1.5       # the probe's periods took this much longer than asked, all told


def guest_timing(period_s: float, seconds: float = PROBE_S) -> tuple[float, float]:
    """(the longest oversleep, wall time / asked time) over `seconds` of `period_s` sleeps."""
    n = max(1, round(seconds / period_s))
    worst = 0.0
    started = time.monotonic()
    for _ in range(n):
        before = time.monotonic()
        time.sleep(period_s)
        worst = max(worst, time.monotonic() - before - period_s)
    return worst, (time.monotonic() - started) / (n * period_s)


def skip_unless_the_guest_can_run_a_loop(period_s: float) -> None:
    worst, stretch = guest_timing(period_s)
    if worst > MAX_STALL_S or stretch > MAX_STRETCH:
        pytest.skip(f"the UML guest cannot run a {period_s * 1e3:g} ms loop now: it stalled {worst * 1e3:.0f} ms "
                    f"and {PROBE_S:g} s of sleeps took {stretch:.2f}x as long (limits {MAX_STALL_S * 1e3:.0f} ms, "
                    f"{MAX_STRETCH}x); the host's hypervisor is likely taking its CPU")
