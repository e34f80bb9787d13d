import math

import pytest

from controllers.registry import build_trajectory
from controllers.types import CylinderParams

KF_OVER_M = 1.5


def _fd(f, t, h=1e-5):
    return (f(t + h) - f(t - h)) / (2 * h)


def _check_derivatives(trajectory, times):
    for t in times:
        r = trajectory.sample(t)
        assert _fd(lambda s: trajectory.sample(s).theta1, t) == pytest.approx(r.theta2, abs=1e-6)
        assert _fd(lambda s: trajectory.sample(s).theta2, t) == pytest.approx(r.theta3, abs=1e-5)
        jerk = _fd(lambda s: trajectory.sample(s).theta3, t)
        assert r.omega == pytest.approx(jerk + KF_OVER_M * r.theta3, abs=1e-4)  # (14)


def test_paper_cosine_values_and_derivatives():
    trajectory = build_trajectory("cosine", viscous_per_mass=KF_OVER_M)
    assert trajectory.duration_s == 2.0
    w = 0.5 * math.pi
    for t in (0.0, 0.3, 1.0, 1.7, 2.0):
        r = trajectory.sample(t)
        assert r.theta1 == pytest.approx(-0.5 * math.cos(w * t), abs=1e-12)
        assert r.theta2 == pytest.approx(0.5 * w * math.sin(w * t), abs=1e-12)
        assert r.theta3 == pytest.approx(0.5 * w * w * math.cos(w * t), abs=1e-12)
        assert r.omega == pytest.approx(-0.5 * w**3 * math.sin(w * t) + KF_OVER_M * 0.5 * w * w * math.cos(w * t))
    _check_derivatives(trajectory, (0.1, 0.77, 1.5, 1.9))
    assert trajectory.max_abs_position() == pytest.approx(0.5)


def test_cosine_takes_kf_over_m_from_the_cylinder():
    cylinder = CylinderParams(mass_kg=4.0, viscous_nspm=30.0)
    r = build_trajectory("cosine", cylinder=cylinder).sample(0.0)
    assert r.omega == pytest.approx(7.5 * r.theta3)


def test_after_the_end_the_final_position_is_held_with_zero_derivatives():
    trajectory = build_trajectory("cosine", amplitude_m=0.2, period_s=2.0, offset_m=0.1, duration_s=1.0)
    r = trajectory.sample(5.0)
    assert (r.theta1, r.theta2, r.theta3, r.omega) == (pytest.approx(0.3), 0.0, 0.0, 0.0)
    before = trajectory.sample(-1.0)
    assert before.theta1 == pytest.approx(-0.1) and before.theta2 == 0.0


def test_point_to_point_duration_and_limits():
    move = build_trajectory("point_to_point", start_m=-0.2, end_m=0.3, duration_s=1.5, viscous_per_mass=KF_OVER_M)
    assert move.sample(0.0).theta1 == pytest.approx(-0.2) and move.sample(1.5).theta1 == pytest.approx(0.3)
    assert move.sample(0.75).theta1 == pytest.approx(0.05)
    _check_derivatives(move, (0.2, 0.6, 1.1, 1.4))
    limited = build_trajectory("point_to_point", start_m=0.0, end_m=0.4, max_velocity_mps=0.5,
                               max_acceleration_mps2=2.0)
    samples = [limited.sample(i * limited.duration_s / 2000) for i in range(2001)]
    assert max(abs(s.theta2) for s in samples) <= 0.5 + 1e-9
    assert max(abs(s.theta3) for s in samples) <= 2.0 + 1e-9
    # one of the two limits is reached (the duration is the shortest that respects both)
    assert max(max(abs(s.theta2) for s in samples) / 0.5, max(abs(s.theta3) for s in samples) / 2.0) > 0.99


def test_sine_and_its_range():
    sine = build_trajectory("sine", amplitude_m=0.1, period_s=1.0, offset_m=-0.05, duration_s=0.6,
                            viscous_per_mass=KF_OVER_M)
    _check_derivatives(sine, (0.05, 0.33, 0.55))
    assert sine.position_range() == (pytest.approx(-0.05 + 0.1 * math.sin(1.2 * math.pi)), pytest.approx(0.05))
    full = build_trajectory("sine", amplitude_m=0.1, period_s=1.0, offset_m=-0.05, duration_s=3.0)
    assert full.position_range() == (pytest.approx(-0.15), pytest.approx(0.05))
    short = build_trajectory("sine", amplitude_m=0.1, period_s=1.0, duration_s=0.1)
    assert short.position_range()[1] == pytest.approx(0.1 * math.sin(0.2 * math.pi))
    assert short.position_range()[0] == pytest.approx(0.0)


def test_segments_chain_and_stay_continuous():
    trajectory = build_trajectory("segments", viscous_per_mass=KF_OVER_M, segments=[
        {"kind": "point_to_point", "start_m": 0.0, "end_m": 0.2, "duration_s": 1.0},
        {"kind": "hold", "duration_s": 0.5},
        {"kind": "point_to_point", "end_m": -0.3, "duration_s": 2.0},
    ])
    assert trajectory.duration_s == pytest.approx(3.5)
    assert trajectory.sample(1.2).theta1 == pytest.approx(0.2)
    assert trajectory.sample(3.5).theta1 == pytest.approx(-0.3)
    assert trajectory.max_abs_position() == pytest.approx(0.3)
    for t in (0.999999, 1.000001, 1.5, 2.5):
        assert abs(trajectory.sample(t).theta1 - trajectory.sample(t + 1e-7).theta1) < 1e-6
    _check_derivatives(trajectory, (0.5, 2.5))


def test_bad_trajectories_are_refused():
    with pytest.raises(ValueError, match="continuous"):
        build_trajectory("segments", segments=[
            {"kind": "hold", "position_m": 0.0, "duration_s": 1.0},
            {"kind": "point_to_point", "start_m": 0.1, "end_m": 0.2, "duration_s": 1.0}])
    with pytest.raises(ValueError, match="unknown trajectory kind"):
        build_trajectory("spiral")
    with pytest.raises(ValueError, match=r"sine: unknown parameter 'amplitude' \(it takes amplitude_m, "):
        build_trajectory("sine", amplitude=0.1)
    with pytest.raises(ValueError, match=r"^segment 1: hold: unknown parameter 'position' \(it takes duration_s, position_m\)"):
        build_trajectory("segments", segments=[{"kind": "point_to_point", "start_m": 0.0, "end_m": 0.1, "duration_s": 1.0},
                                               {"kind": "hold", "position": 0.1, "duration_s": 1.0}])
    with pytest.raises(ValueError, match="positive"):
        build_trajectory("point_to_point", start_m=0.0, end_m=1.0, duration_s=-1.0)


# --- the jerk-limited approach move -------------------------------------------------------

from itertools import pairwise  # noqa: E402

from controllers.trajectories import ApproachLimits, JerkLimitedMove, approach  # noqa: E402

LIMITS = dict(max_velocity_mps=0.25, max_acceleration_mps2=1.0, max_jerk_mps3=10.0)


def _samples(move, n=20001):
    return [move.local(i * move.duration_s / (n - 1)) for i in range(n)]


@pytest.mark.parametrize("start, end", [(0.5, -0.5), (-0.3, 0.1), (0.0, 0.05), (0.2, 0.2001), (-0.1, -0.1 - 2e-6)])
def test_double_s_keeps_every_limit_and_ends_at_rest(start, end):
    move = JerkLimitedMove(start, end, **LIMITS)
    samples = _samples(move)
    assert samples[0] == (start, 0.0, 0.0, pytest.approx(math.copysign(10.0, end - start)))
    assert move.local(move.duration_s) == (end, 0.0, 0.0, 0.0)
    assert max(abs(s[1]) for s in samples) <= 0.25 * (1 + 1e-12)
    assert max(abs(s[2]) for s in samples) <= 1.0 * (1 + 1e-12)
    assert max(abs(s[3]) for s in samples) <= 10.0
    low, high = sorted((start, end))
    assert all(low - 1e-12 <= s[0] <= high + 1e-12 for s in samples)                # no overshoot
    assert all(math.copysign(1.0, end - start) * s[1] >= -1e-15 for s in samples)   # never backwards
    # Continuous position, velocity and acceleration everywhere (the knots included), even to the end.
    just_before = move.local(move.duration_s * (1 - 1e-12))
    assert just_before[0] == pytest.approx(end, abs=1e-12) and abs(just_before[1]) < 1e-10
    steps = [abs(b[k] - a[k]) for a, b in pairwise(samples) for k in (0, 1, 2)]
    assert max(steps) < 10.0 * move.duration_s / 20000 * 1.01


def test_double_s_durations_are_the_time_optimal_ones():
    # Long: every limit reached, T = d/v + v/a + a/j.
    assert JerkLimitedMove(0.5, -0.5, **LIMITS).duration_s == pytest.approx(1.0 / 0.25 + 0.25 / 1.0 + 1.0 / 10.0)
    # Short: neither v_max nor a_max reached, four jerk ramps of (d / 2j)^(1/3).
    short = JerkLimitedMove(0.0, 1e-3, **LIMITS)
    assert short.duration_s == pytest.approx(4 * (1e-3 / 20.0) ** (1 / 3))
    assert short.peak_velocity_mps == pytest.approx(max(abs(s[1]) for s in _samples(short)), rel=1e-6)
    # In between: a_max reached, v_max not.
    middle = JerkLimitedMove(0.0, 0.05, **LIMITS)
    assert max(abs(s[2]) for s in _samples(middle)) == pytest.approx(1.0)
    assert middle.peak_velocity_mps < 0.25


def test_approach_is_a_trajectory_with_derivatives_and_a_settling_hold():
    limits = ApproachLimits(**LIMITS, settle_s=0.3, tolerance_m=1e-3)
    trajectory = approach(0.5, -0.5, limits, viscous_per_mass=KF_OVER_M)
    move_s = 4.35
    assert trajectory.duration_s == pytest.approx(move_s + 0.3)
    assert trajectory.sample(0.0).theta1 == 0.5 and trajectory.sample(move_s + 0.1).theta1 == -0.5
    assert trajectory.position_range() == (-0.5, 0.5)
    _check_derivatives(trajectory, (0.05, 0.2, 1.3, 4.2, 4.3))   # inside the phases, away from the knots


def test_no_approach_within_the_tolerance_and_bad_limits_are_refused():
    limits = ApproachLimits(tolerance_m=1e-3)
    assert approach(-0.5, -0.5, limits, KF_OVER_M) is None
    assert approach(-0.4995, -0.5, limits, KF_OVER_M) is None
    assert approach(-0.498, -0.5, limits, KF_OVER_M) is not None
    with pytest.raises(ValueError, match="max_jerk_mps3"):
        ApproachLimits(max_jerk_mps3=0.0)
    with pytest.raises(ValueError, match="settle_s"):
        ApproachLimits(settle_s=-1.0)
    with pytest.raises(ValueError, match="distinct"):
        JerkLimitedMove(0.1, 0.1, **LIMITS)
