"""The force observer: gains, convergence on a known plant, the Coulomb structure, missing samples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.observer import (
    MAX_POLE_T,
    ForceObserver,
    ForceObserverParams,
    observer_bandwidth,
    placement_gains,
    transition,
)
from controllers.types import CylinderParams

C = CylinderParams()
T = 1e-3
AREA = C.area_a_m2


def test_gains_put_every_error_pole_where_asked() -> None:
    phi, _ = transition(C, T)
    gains = placement_gains(phi, math.exp(-120.0 * T))
    error = (np.eye(3) - np.outer(gains, [1.0, 0.0, 0.0])) @ phi
    assert np.allclose(np.linalg.eigvals(error), math.exp(-120.0 * T), atol=1e-4)


def test_bandwidth_is_derived_from_the_tracking_poles_and_capped_by_the_sample_rate() -> None:
    assert observer_bandwidth((-15.0, -15.0, -15.0), T) == pytest.approx(120.0)
    assert observer_bandwidth((-200.0, -200.0, -200.0), T) == pytest.approx(MAX_POLE_T / T)


def pressures_for(force: float) -> tuple[float, float]:
    """Chamber pressures whose net force is `force` (around 3 bar)."""
    return 3.0e5 + 0.5 * force / AREA, 3.0e5 - 0.5 * force / AREA


def simulate_sliding(observer: ForceObserver, friction: float, seconds: float = 0.4,
                     resolution: float = 1e-6) -> tuple[float, float, tuple[float, float, float, float]]:
    """A piston pushed by a sinusoidal force against a constant friction; the encoder quantises."""
    x, v, sub = 0.0, 0.2, 20
    estimate = (0.0, 0.0, 0.0, 0.0)
    for n in range(int(seconds / T)):
        force = friction + 30.0 * math.sin(2.0 * math.pi * n * T) + C.viscous_nspm * 0.2
        for _ in range(sub):
            a = (force - C.viscous_nspm * v - friction) / C.mass_kg
            x, v = x + v * T / sub, v + a * T / sub
        pa, pb = pressures_for(force)
        estimate = observer.update((n + 1) * T, round(x / resolution) * resolution, pa, pb)
    return x, v, estimate


@pytest.mark.parametrize("model", ["lumped", "coulomb"])
def test_velocity_acceleration_and_friction_converge_on_a_sliding_piston(model: str) -> None:
    observer = ForceObserver(C, ForceObserverParams(bandwidth_rad_s=120.0, model=model))
    _, v, (_, v_hat, a_hat, d_hat) = simulate_sliding(observer, friction=20.0)
    assert v_hat == pytest.approx(v, abs=2e-3)
    assert d_hat == pytest.approx(20.0, abs=1.0)
    assert math.isfinite(a_hat)


def test_a_piston_at_rest_starts_with_the_force_the_model_can_hold() -> None:
    held = ForceObserver(C, ForceObserverParams(model="lumped", static_n=45.0))
    pa, pb = pressures_for(30.0)
    assert held.update(0.0, -0.1, pa, pb)[3] == pytest.approx(30.0)
    frictionless = ForceObserver(C, ForceObserverParams(model="lumped"))
    assert frictionless.update(0.0, -0.1, pa, pb)[3] == 0.0      # the model says nothing holds it


def test_coulomb_model_jumps_to_the_coulomb_level_when_the_encoder_leaves_rest() -> None:
    observer = ForceObserver(C, ForceObserverParams(model="coulomb", static_n=45.0, coulomb_n=20.0))
    pa, pb = pressures_for(40.0)
    for n in range(20):                                   # stuck: d^ holds the 40 N
        d_stuck = observer.update(n * T, 0.0, pa, pb)[3]
    assert d_stuck == pytest.approx(40.0, abs=1.0)
    d_moving = observer.update(20 * T, 5e-6, pa, pb)[3]   # 5 counts forwards: broke away
    assert d_moving == pytest.approx(20.0)
    assert observer.coulomb_n == pytest.approx(20.0)


def test_missing_samples_predict_and_a_long_gap_restarts_at_rest() -> None:
    observer = ForceObserver(C, ForceObserverParams(model="lumped"))
    pa, pb = pressures_for(0.0)
    observer.update(0.0, 0.0, pa, pb)
    for n in range(1, 4):
        x, v, a, d = observer.update(n * T, math.nan, math.nan, math.nan)
        assert all(math.isfinite(value) for value in (x, v, a, d))
    x, v, _, _ = observer.update(0.1, 0.01, pa, pb)       # 100 ms later: restart where the encoder is
    assert (x, v) == (0.01, 0.0)


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="unknown observer model"):
        ForceObserverParams(model="kalman")
    with pytest.raises(ValueError, match="bandwidth_rad_s"):
        ForceObserverParams(bandwidth_rad_s=2000.0)
    with pytest.raises(ValueError, match="static_n"):
        ForceObserverParams(static_n=-1.0)


def test_a_clock_that_goes_back_restarts_instead_of_adapting_with_a_negative_dt() -> None:
    """A caller that restarts its time without reset(): the observer starts again at rest where the
    encoder is, instead of correcting without predicting (and growing Fc^ and r without bound)."""
    observer = ForceObserver(C, ForceObserverParams(static_n=45.0, coulomb_n=20.0))
    pa, pb = pressures_for(-20.0)
    x = 0.0
    for k in range(1000):                 # sliding in -x, then at rest: Fc^ folded into r
        x = -0.05 * min(k, 500) * T
        observer.update(k * T, x, pa, pb)
    pa, pb = pressures_for(30.0)
    for k in range(200):                  # the time restarts at 0; the piston slides off in +x
        _, v, _, d = observer.update(k * T, x + 0.05 * k * T, pa, pb)
        assert abs(d) <= 60.0 and abs(v) < 0.1   # it slides at 0.05 m/s
    assert 0.0 <= observer.coulomb_n <= 30.0
