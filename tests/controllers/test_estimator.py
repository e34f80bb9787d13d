"""Estimator accuracy on the paper's cosine quantised to 1 um at 1 kHz (thresholds: READING-scale needs,
the friction compensation compares accelerations of order 1 m/s^2)."""

import math

import numpy as np
import pytest

from controllers.estimator import GAP_PERIODS, EstimatorParams, SlidingPolyFit, TrackingObserver, observer_gains

T, Q = 1e-3, 1e-6
W = 0.5 * math.pi


def _truth(t):
    return -0.5 * math.cos(W * t), 0.5 * W * math.sin(W * t), 0.5 * W * W * math.cos(W * t)


def _quantised(t):
    return round(_truth(t)[0] / Q) * Q


def _rms_errors(estimates):
    """rms velocity and acceleration error of (cycle time, time the estimate refers to, v, a), after 0.3 s."""
    dv, da = [], []
    for t, t_of_estimate, v, a in estimates:
        if t > 0.3:
            _, v_true, a_true = _truth(t_of_estimate)
            dv.append(v - v_true)
            da.append(a - a_true)
    return math.sqrt(np.mean(np.square(dv))), math.sqrt(np.mean(np.square(da)))


def _errors(estimator, drop_every=0, t_end=4.0):
    estimator.reset(_quantised(0.0))

    def estimates():
        for n in range(int(t_end / T)):
            t = n * T
            missing = drop_every and n % drop_every == 0 and n > 0
            _, v, a = estimator.update(t, None if missing else _quantised(t))
            yield t, t, v, a

    return _rms_errors(estimates())


@pytest.mark.parametrize("make", [lambda: TrackingObserver(), lambda: SlidingPolyFit(EstimatorParams(kind="polyfit"))],
                         ids=["observer", "polyfit"])
def test_accuracy_with_1um_quantisation(make):
    rms_v, rms_a = _errors(make())
    assert rms_v < 1e-3      # 0.1 % of the 0.79 m/s peak
    assert rms_a < 0.05      # 4 % of the 1.23 m/s^2 peak


@pytest.mark.parametrize("make", [lambda: TrackingObserver(), lambda: SlidingPolyFit(EstimatorParams(kind="polyfit"))],
                         ids=["observer", "polyfit"])
def test_missing_samples_are_predicted(make):
    rms_v, rms_a = _errors(make(), drop_every=4)
    assert rms_v < 2e-3 and rms_a < 0.1


def test_first_sample_initialises_and_rest_is_quiet():
    observer = TrackingObserver()
    assert observer.update(0.0, None) == (0.0, 0.0, 0.0)
    assert observer.update(0.001, 0.123) == (0.123, 0.0, 0.0)
    for n in range(2, 500):  # sitting between two counts, flickering
        p, v, a = observer.update(n * T, 0.123 + (Q if n % 2 else 0.0))
    assert abs(p - (0.123 + Q / 2)) < 1e-6 and abs(v) < 1e-3 and abs(a) < 0.5


def test_observer_gains_place_a_triple_pole():
    l1, l2, l3 = observer_gains(T, 150.0)
    f = np.array([[1, T, T * T / 2], [0, 1, T], [0, 0, 1]])
    closed = (np.eye(3) - np.outer([l1, l2, l3], [1, 0, 0])) @ f
    assert np.allclose(np.linalg.eigvals(closed), math.exp(-150.0 * T), atol=2e-4)


def test_constant_velocity_after_reset_is_tracked_without_bias():
    observer = TrackingObserver()
    observer.reset(0.0)
    for n in range(1, 1000):
        p, v, a = observer.update(n * T, round(0.2 * n * T / Q) * Q)
    assert v == pytest.approx(0.2, abs=2e-4) and abs(a) < 0.05


def test_a_long_gap_restarts_instead_of_extrapolating_the_acceleration():
    observer = TrackingObserver(EstimatorParams(sample_period_s=T))
    observer.reset(0.0)
    for n in range(1, 200):                       # a hard start: 20 m/s^2 for 0.2 s, v ends near 4 m/s
        observer.update(n * T, 10.0 * (n * T) ** 2)
    t_last, x_last = 199 * T, 10.0 * (199 * T) ** 2
    gap = 0.1                                     # the loop stalls 100 ms; the piston has stopped meanwhile
    _, v, a = observer.update(t_last + gap, x_last + 0.05)
    assert a == 0.0
    assert abs(v) < 1.0                           # from the two positions (~0.5 m/s), not 4 + 20 * 0.1 = 6 m/s


def test_lost_positions_stop_the_extrapolation_and_restart_from_the_mean_velocity():
    """The loop runs on, but the encoder is silent for 40 periods (a stalled device, lost frames)."""
    observer = TrackingObserver(EstimatorParams(sample_period_s=T))
    observer.reset(0.0)
    for n in range(1, 200):                       # 20 m/s^2 for 0.2 s: the observer holds a ~ 20
        observer.update(n * T, 10.0 * (n * T) ** 2)
    t_last, x_last = 199 * T, 10.0 * (199 * T) ** 2
    coasting = [observer.update(t_last + k * T, None) for k in range(1, 41)]
    assert all(a == 0.0 for _, _, a in coasting[GAP_PERIODS:])
    v_held = coasting[-1][1]
    assert abs(v_held - 4.0) < 0.2                # held near the last estimate, not 4 + 20 * 0.04
    x_back = x_last + 0.06                        # the piston went on at ~1.5 m/s meanwhile
    _, v, a = observer.update(t_last + 41 * T, x_back)
    assert v == pytest.approx(0.06 / (41 * T))    # the mean velocity across the silence
    assert a == 0.0
    for k in range(42, 60):                       # then it tracks again from there
        _, v, _ = observer.update(t_last + k * T, x_back + (k - 41) * T * 1.5)
    assert abs(v - 1.5) < 0.1


def _late_answers(seed: int, cycles: int) -> list[int | None]:
    """For each cycle, the SYNC whose sample it takes (None: nothing new): each SYNC's answer comes in its
    own cycle, one or two cycles late, or never (seeded); a cycle takes the newest that has come, once."""
    rng = np.random.default_rng(seed)
    arrives = {k: k + int(rng.choice([0, 1, 2], p=[0.5, 0.3, 0.2])) for k in range(cycles) if rng.random() > 0.05}
    taken, last = [], -1
    for n in range(cycles):
        newest = max((k for k, at in arrives.items() if k > last and at <= n and k >= n - 2), default=None)
        taken.append(newest)
        last = newest if newest is not None else last
    return taken


def _late_errors(estimator, at_its_own_time: bool, seed: int = 7, t_end: float = 4.0):
    """rms velocity and acceleration error when samples come late; the estimate compared with the truth at
    the time it refers to (the newest time the estimator was given)."""
    estimator.reset(_quantised(0.0))

    def estimates():
        newest = 0.0
        for n, k in enumerate(_late_answers(seed, int(t_end / T))):
            t = n * T
            if k is None:
                _, v, a = estimator.update(t, None)
                newest = t
            else:
                t_k = k * T if at_its_own_time else t    # not at its own time: the sample read as the cycle's own
                _, v, a = estimator.update(t_k, _quantised(k * T))
                newest = max(newest, t_k)
            yield t, newest, v, a

    return _rms_errors(estimates())


@pytest.mark.parametrize("make", [lambda: TrackingObserver(), lambda: SlidingPolyFit(EstimatorParams(kind="polyfit"))],
                         ids=["observer", "polyfit"])
def test_a_sample_that_came_late_is_taken_at_its_own_time(make):
    """Answers one or two cycles late, taken after the estimator predicted past their time: as accurate as
    samples that are merely missing; the same samples read as each cycle's own are far noisier."""
    rms_v, rms_a = _late_errors(make(), at_its_own_time=True)
    assert rms_v < 2e-3 and rms_a < 0.1
    naive_v, naive_a = _late_errors(make(), at_its_own_time=False)
    assert naive_a > 3 * rms_a and naive_v > rms_v, (rms_v, rms_a, naive_v, naive_a)
