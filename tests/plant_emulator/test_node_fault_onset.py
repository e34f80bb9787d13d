"""Frame loss and latency that start while the rig moves (drop_after_s, latency_after_s, model time)."""

from __future__ import annotations

import pytest

from plant_emulator.faults import FaultInjector, FaultParams
from tests.plant_emulator.test_node import Setup, make_setup, started


@pytest.fixture
def node():
    made: list[Setup] = []

    def factory(**kwargs) -> Setup:
        s = started(make_setup(**kwargs))
        made.append(s)
        return s

    yield factory
    for s in made:
        for bus in s.buses:
            bus.shutdown()


def sensor_answers(s: Setup, frames) -> int:
    ids = s.rig.protocol.ids
    return sum(m.arbitration_id in (ids.encoder, ids.pressures) for m in frames)


def test_drops_start_at_drop_after_s_of_model_time(node) -> None:
    # lockstep: one period per SYNC, so the onset is an exact cycle (and no SYNC is refused as stale)
    s = node(faults=FaultParams(drop_rate=1.0, drop_after_s=0.05), lockstep=True, period_s=1e-3)
    answered = [sensor_answers(s, s.cycle(spool_m=(0.0,))[1]) for _ in range(100)]
    assert answered[:50] == [2] * 50 and answered[52:] == [0] * 48   # the enabling SYNC samples t = 0
    assert s.node.stats.frames_dropped >= 48 * 2


def test_latency_starts_at_latency_after_s_of_model_time(node) -> None:
    s = node(faults=FaultParams(latency_s=0.5, latency_after_s=0.02))
    on_time = [sensor_answers(s, s.cycle(spool_m=(0.0,))[1]) for _ in range(10)]
    assert on_time == [2] * 10                        # 10 ms of model time: before the onset
    for _ in range(30):
        s.cycle(spool_m=(0.0,))
    late = [sensor_answers(s, s.cycle(spool_m=(0.0,))[1]) for _ in range(10)]
    assert late == [0] * 10                           # held back half a second now


def test_a_zero_onset_keeps_the_old_meaning_from_the_first_sync() -> None:
    injector = FaultInjector(FaultParams(drop_rate=1.0, latency_s=0.02))
    assert injector.drop(0.0) and injector.latency_s(0.0) == 0.02
    later = FaultInjector(FaultParams(drop_rate=1.0, drop_after_s=1.0, latency_s=0.02, latency_after_s=2.0))
    assert not later.drop(0.99) and later.drop(1.0) and later.latency_s(1.99) == 0.0 and later.latency_s(2.0) == 0.02
    assert later.params.describe() == "drop_rate=1 drop_after_s=1 latency_s=0.02 latency_after_s=2"


@pytest.mark.parametrize("key", ["drop_after_s", "latency_after_s"])
def test_an_onset_must_be_a_time(key: str) -> None:
    with pytest.raises(ValueError, match=key):
        FaultParams(**{key: -1.0})
    with pytest.raises(ValueError, match=key):
        FaultParams(**{key: float("nan")})
