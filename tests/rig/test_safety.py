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
