"""SensorEstimation: a position that answers an earlier SYNC (Sample.position_lag_s) is put at its own time
and the estimate carried forward to now, so a measurement one period old costs no position error."""

from __future__ import annotations

import pytest

from controllers.estimator import EstimatorParams, build_estimator
from rig.estimation import SensorEstimation
from rig.rig_io import Sample

T = 1e-3
V = 0.6          # m/s: the paper's cosine near its fastest


def _sample(n: int, lag_periods: int | None) -> Sample:
    """Cycle n's sample: the position of SYNC n - lag (None: nothing new this cycle)."""
    if lag_periods is None:
        return Sample(fresh_pressure=True, pressure_a_pa=4e5, pressure_b_pa=4e5)
    return Sample(position_m=V * (n - lag_periods) * T, fresh_position=True, position_lag_s=lag_periods * T,
                  fresh_pressure=True, pressure_a_pa=4e5, pressure_b_pa=4e5)


@pytest.mark.parametrize("kind", ["observer", "polyfit"])
@pytest.mark.parametrize("pattern", [(1,), (0, None, 1), (0, None, None, 2), (0, 1, None, 1)],
                         ids=["always-one-late", "late-after-a-gap", "two-late", "mixed"])
def test_late_positions_estimate_now_as_on_time_ones_do(kind: str, pattern: tuple[int | None, ...]) -> None:
    estimation = SensorEstimation(build_estimator(EstimatorParams(kind=kind, sample_period_s=T)))
    worst_p = worst_v = 0.0
    for n in range(600):
        state = estimation.estimate(n * T, _sample(n, pattern[n % len(pattern)]))
        if n > 300:
            worst_p = max(worst_p, abs(state.x1 - V * n * T))
            worst_v = max(worst_v, abs(state.x2 - V))
    assert worst_p < 0.02 * V * T and worst_v < 0.01 * V, (worst_p, worst_v)


def test_a_late_position_read_as_this_cycles_own_is_one_period_behind() -> None:
    """What the loop saw before Sample.position_lag_s: the same samples without their lag."""
    estimation = SensorEstimation(build_estimator(EstimatorParams(sample_period_s=T)))
    for n in range(400):
        sample = _sample(n, 1)
        sample.position_lag_s = 0.0
        state = estimation.estimate(n * T, sample)
    assert state.x1 == pytest.approx(V * (n - 1) * T, abs=0.02 * V * T)

