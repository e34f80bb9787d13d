"""`rig emulate`'s ready line means steady state: an independent python-can master started at that line,
right after (and while) both CPUs were busy, gets >= 99 % of its first 1000 SYNCs answered by the encoder
and the pressures (issue #24: once 435 of the first 500, with 46-134 SYNCs "too stale to answer")."""

from __future__ import annotations

import re

import pytest

from tests.system.netns import NetNs
from tests.system.ready_master import SYNCS, answers_after_ready

pytestmark = [pytest.mark.system, pytest.mark.netns, pytest.mark.slow, pytest.mark.realtime]

HEAVY_S = 4.0      # both CPUs busy this long (python loops at the test's own priority)
ATTEMPTS = 3
MAX_STEAL_FRACTION = 0.05    # as tests/realtime_gate.py: more stolen, and real time was not this machine's to give


@pytest.mark.parametrize("during", [False, True], ids=["right_after_cpu_heavy", "starting_during_cpu_heavy"])
def test_the_first_1000_syncs_after_ready_are_answered(netns: NetNs, during: bool) -> None:
    """An attempt below 99 % is excused (and repeated) only when the emulator says it was held up (SYNCs it
    found queued too long to answer: a stalled vCPU); a shortfall that comes every attempt still fails."""
    excused, robbed = [], 0
    for _ in range(ATTEMPTS):
        got = answers_after_ready(netns, heavy_s=HEAVY_S, during=during)
        ready = got.output.splitlines()[0]
        assert "warmed up in " in ready, ready
        assert len(got.encoder) == SYNCS
        both = got.answered()
        answered = sum(both)
        if answered >= 0.99 * SYNCS:
            return
        stale = re.search(r"(\d+) too stale to answer", got.output)
        held_up = int(stale.group(1)) if stale else 0
        shortfall = (f"{answered} of the first {SYNCS} SYNCs answered ({sum(both[:500])} of the first 500), "
                     f"{held_up} too stale: {got.output.splitlines()[-1]}")
        assert held_up > 0, shortfall
        if got.stolen > MAX_STEAL_FRACTION:   # the hypervisor took the vCPUs while it answered: not a warm-up gap
            robbed += 1
            shortfall += f" ({got.stolen:.1%} of the CPU stolen by the hypervisor meanwhile)"
        excused.append(shortfall)
    if robbed == ATTEMPTS:
        pytest.skip("every attempt robbed of its CPU by the VM's hypervisor while it answered: " + "; ".join(excused))
    pytest.fail(f"below 99 % in all {ATTEMPTS} attempts, each held up: " + "; ".join(excused))
