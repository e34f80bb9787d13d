"""Each safety check alone."""

import math

from controllers.types import Reference, State
from rig.safety import SafetyLimits, SafetySupervisor
from tests.rig.fakes import RampTrajectory

LIMITS = SafetyLimits(
    soft_limits_m=(-0.4, 0.4), braking_mps2=10.0, following_error_m=0.02, stale_cycles=3,
    pressure_range_pa=(0.5e5, 7e5), max_spool_m=1e-3,
)
REF = Reference(0.0, 0.0, 0.0, 0.0)


def check(state: State, ref: Reference = REF, fresh=(True, True), pressures=True) -> str | None:
    return SafetySupervisor(LIMITS).check(state, ref, fresh[0], fresh[1], pressures)


def test_quiet_state_passes() -> None:
    assert check(State(0.0, 0.0, 4e5, 4e5)) is None


def test_soft_limit_includes_the_braking_margin() -> None:
    # 0.35 m moving out at 1 m/s needs 0.05 m to stop at 10 m/s^2: stops at exactly 0.40 (ok) ...
    assert check(State(0.349, 1.0, 4e5, 4e5), Reference(0.349, 1.0, 0, 0)) is None
    # ... at 1.2 m/s it would stop at 0.422: trip before reaching the limit.
    reason = check(State(0.35, 1.2, 4e5, 4e5), Reference(0.35, 1.2, 0, 0))
    assert reason is not None and reason.startswith("soft limit")
    # moving inwards near the limit is fine
    assert check(State(0.39, -1.0, 4e5, 4e5), Reference(0.39, -1.0, 0, 0)) is None


def test_following_error() -> None:
    reason = check(State(0.03, 0.0, 4e5, 4e5))
    assert reason is not None and "following error +30.0 mm" in reason


def test_pressure_out_of_range_only_when_measured() -> None:
    assert "pressure A" in check(State(0.0, 0.0, 7.5e5, 4e5))
    assert check(State(0.0, 0.0, math.nan, math.nan), pressures=False) is None


def test_staleness_counts_consecutive_cycles() -> None:
    supervisor = SafetySupervisor(LIMITS)
    state = State(0.0, 0.0, 4e5, 4e5)
    assert supervisor.check(state, REF, False, True, True) is None
    assert supervisor.check(state, REF, False, True, True) is None
    assert supervisor.check(state, REF, True, True, True) is None      # a fresh frame resets the count
    results = [supervisor.check(state, REF, False, True, True) for _ in range(3)]
    assert results[:2] == [None, None] and "encoder" in results[2]


def test_clamp_limits_and_replaces_nan() -> None:
    supervisor = SafetySupervisor(LIMITS)
    assert supervisor.clamp((2e-3,)) == (1e-3,)
    assert supervisor.clamp((-5e-3, math.nan)) == (-1e-3, 0.0)


def test_refuse_trajectory_outside_limits() -> None:
    supervisor = SafetySupervisor(LIMITS)
    assert supervisor.refuse_trajectory(RampTrajectory(duration_s=1.0, speed_mps=0.3)) is None
    reason = supervisor.refuse_trajectory(RampTrajectory(duration_s=1.0, speed_mps=0.5))
    assert reason is not None and "outside safety.soft_limits_m" in reason


def test_armed_outside_the_soft_limits_it_may_only_come_back_in() -> None:
    # After commissioning the soft limits sit inside the end stops: a piston resting on a stop starts outside them.
    supervisor = SafetySupervisor(LIMITS)
    ref = Reference(-0.45, 0.0, 0.0, 0.0)
    assert supervisor.check(State(-0.45, 0.0, 4e5, 4e5), ref, True, True, True) is None       # at rest outside
    assert supervisor.check(State(-0.44, 0.3, 4e5, 4e5), ref, True, True, True) is None       # coming back in
    reason = supervisor.check(State(-0.452, -0.1, 4e5, 4e5), ref, True, True, True)
    assert reason is not None and "started outside [-0.4, 0.4] at -0.4500 m" in reason         # further out: trip


def test_once_back_inside_the_ordinary_rule_holds() -> None:
    supervisor = SafetySupervisor(LIMITS)
    assert supervisor.check(State(0.45, -0.2, 4e5, 4e5), Reference(0.45, 0, 0, 0), True, True, True) is None
    assert supervisor.check(State(0.39, -0.2, 4e5, 4e5), Reference(0.39, 0, 0, 0), True, True, True) is None
    reason = supervisor.check(State(0.41, 0.1, 4e5, 4e5), Reference(0.41, 0, 0, 0), True, True, True)
    assert reason is not None and reason.startswith("soft limit: position +0.4100 m")


def test_leaving_the_soft_limits_mid_run_trips_as_before() -> None:
    supervisor = SafetySupervisor(LIMITS)
    assert supervisor.check(State(0.0, 0.0, 4e5, 4e5), REF, True, True, True) is None
    assert supervisor.check(State(0.401 + LIMITS.limit_tolerance_m, 0.0, 4e5, 4e5), REF, True, True, True) is not None



def _arrive_on_the_end_stop(speed_mps: float, lag_periods: int, reading_every: int | None,
                            ends_known: bool = True) -> str | None:
    """A piston at speed_mps stopped dead by the -0.5 m end stop, which is also the soft limit (the
    paper's rig), its encoder readings lag_periods SYNCs late and in one cycle of reading_every (None:
    the check is not given them): the rig's estimation, then the check."""
    from controllers.estimator import EstimatorParams, build_estimator
    from rig.estimation import SensorEstimation
    from rig.rig_io import Sample

    period = 1e-3
    ends = (-0.5, 0.5) if ends_known else (-math.inf, math.inf)
    limits = SafetyLimits(soft_limits_m=(-0.5, 0.5), braking_mps2=50.0, following_error_m=0.05, stale_cycles=5,
                          pressure_range_pa=(0.5e5, 7e5), max_spool_m=1e-3, cylinder_ends_m=ends)
    supervisor = SafetySupervisor(limits)
    estimation = SensorEstimation(build_estimator(EstimatorParams(sample_period_s=period)))
    for n in range(400):
        sampled_at = (n - lag_periods) * period
        position = round(max(-0.5, -0.5 + speed_mps * (0.2 - sampled_at)) * 1e6) / 1e6   # on the stop at 0.2 s; 1 um
        fresh = reading_every is None or n % reading_every == 0
        sample = Sample(position_m=position, fresh_position=fresh, position_lag_s=lag_periods * period,
                        fresh_pressure=True, pressure_a_pa=4e5, pressure_b_pa=4e5)
        state = estimation.estimate(n * period, sample)
        reading = position if reading_every is not None and fresh else math.nan
        reason = supervisor.check(state, Reference(position, 0.0, 0.0, 0.0), fresh, True, True, reading)
        if reason is not None:
            return reason
    return None


def test_a_piston_stopped_by_its_end_stop_is_where_the_encoder_says_not_where_the_estimate_coasts() -> None:
    # The estimate carries a piston stopped dead on past the stop for a few ms (0.1 m/s, readings
    # 3 SYNCs late: 0.4 mm); by the estimate alone the soft limit on the cylinder's end trips.
    coasting = _arrive_on_the_end_stop(0.1, 3, None, ends_known=False)
    assert coasting is not None and coasting.startswith("soft limit: position -0.500")
    for lag in (0, 1, 3):
        for every in (1, 2, 3):      # a cycle without a reading has the estimate, held inside the cylinder
            assert _arrive_on_the_end_stop(0.1, lag, every) is None, (lag, every)


def test_arriving_on_the_end_stop_faster_than_the_braking_allows_still_trips() -> None:
    # 0.3 m/s needs 0.9 mm at 50 m/s^2: more than the 0.2 mm tolerance, as before.
    reason = _arrive_on_the_end_stop(0.3, 0, 1)
    assert reason is not None and reason.startswith("soft limit")


def test_a_reading_beyond_the_cylinder_s_end_is_not_held_in() -> None:
    # plant.stroke_m shorter than the cylinder (or a wrong zero): the encoder is believed.
    limits = SafetyLimits(soft_limits_m=(-0.5, 0.5), braking_mps2=50.0, following_error_m=0.05, stale_cycles=5,
                          pressure_range_pa=(0.5e5, 7e5), max_spool_m=1e-3, cylinder_ends_m=(-0.5, 0.5))
    supervisor, ref = SafetySupervisor(limits), Reference(-0.49, 0, 0, 0)
    assert supervisor.check(State(-0.49, 0.0, 4e5, 4e5), ref, True, True, True, -0.49) is None
    assert supervisor.check(State(-0.5003, -0.01, 4e5, 4e5), ref, False, True, True) is None   # no reading: held in
    reason = supervisor.check(State(-0.49, 0.0, 4e5, 4e5), ref, True, True, True, -0.502)
    assert reason is not None and reason.startswith("soft limit")
