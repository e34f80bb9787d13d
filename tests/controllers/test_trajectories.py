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
    with pytest.raises(ValueError, match="bad parameters"):
        build_trajectory("sine", amplitude=0.1)
    with pytest.raises(ValueError, match="positive"):
        build_trajectory("point_to_point", start_m=0.0, end_m=1.0, duration_s=-1.0)
