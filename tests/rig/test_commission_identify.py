"""The identification maths of rig commission on synthetic measurements (no loop, no plant)."""

from __future__ import annotations

import numpy as np
import pytest

from rig.commission import identify


def staircase_rates(edge: float, sign: float, step: float, slope: float, noise: float, rng) -> list[tuple[float, float]]:
    """Chamber A's pressure rate on a staircase: zero inside the band, linear in the opening beyond it."""
    start = edge - sign * 20 * step
    commands = [start + sign * i * step for i in range(30)]
    return [(c, slope * max(0.0, sign * (c - edge)) * sign + rng.normal(0, noise)) for c in commands]


@pytest.mark.parametrize("edge, sign", [(-3.1e-5, 1.0), (-8.7e-5, -1.0), (1.23e-4, 1.0)])
def test_band_edge_is_found_within_a_fraction_of_a_step(edge: float, sign: float) -> None:
    rng = np.random.default_rng(4)
    step = 5e-6
    rates = staircase_rates(edge, sign, step, slope=6.6e4 / step, noise=2e3, rng=rng)
    found = identify.band_edge(rates, sign, threshold=2e4)
    assert found == pytest.approx(edge, abs=0.6 * step)


def test_a_slow_exhaust_detected_late_is_extrapolated_back() -> None:
    rng = np.random.default_rng(1)
    step = 5e-6
    edge = -9e-5
    rates = staircase_rates(edge, -1.0, step, slope=0.6e4 / step, noise=1e3, rng=rng)   # weak: 3 steps to the threshold
    assert identify.band_edge(rates, -1.0, threshold=2e4) == pytest.approx(edge, abs=step)


def test_no_edge_when_nothing_flows() -> None:
    rates = [(c, 0.0) for c in np.linspace(-1e-4, 1e-4, 20)]
    assert identify.band_edge(rates, 1.0, threshold=2e4) is None


def test_null_and_band_from_the_edges() -> None:
    offset, band = identify.null_and_band(upper_edge=-3e-5, lower_edge=-9e-5)
    assert offset == pytest.approx(6e-5) and band == pytest.approx(3e-5)


def test_breakaway_force_is_the_force_when_motion_began() -> None:
    t = np.arange(0, 1.0, 1e-3)
    force = -20.0 + 80.0 * t                        # a force ramp from -20 N
    x = np.where(force > 37.0, 0.3 + 0.5 * (t - (57.0 / 80.0)) ** 2, 0.3)
    x = np.round(x / 1e-6) * 1e-6                    # encoder counts
    found = identify.breakaway(t, x, force, 1e-6, threshold_m=5e-5)
    assert found is not None
    assert found.force_n == pytest.approx(37.0, abs=1.0)
    assert identify.breakaway(t, np.full_like(t, 0.3), force, 1e-6, 5e-5) is None


def test_coulomb_and_viscous_from_runs_with_swing() -> None:
    rng = np.random.default_rng(2)
    mass, coulomb, viscous = 14.0, 25.0, 20.0
    runs = []
    for speed in (0.2, -0.2, 0.45, -0.45, 0.8, -0.8):
        t = np.arange(0, 1.3, 1e-3)
        v = speed + 0.05 * np.sin(6.3 * t) + 0.01 * t * np.sign(speed)    # the pneumatic swing and a drift
        a = 0.05 * 6.3 * np.cos(6.3 * t) + 0.01 * np.sign(speed)
        force = mass * a + coulomb * np.sign(v) + viscous * v + rng.normal(0, 0.3, t.size)
        runs.append(identify.Stretch(v, a, force))
    fit = identify.fit_coulomb_viscous(runs, mass)
    assert fit.coulomb_n == pytest.approx(coulomb, rel=0.02)
    assert fit.viscous_nspm == pytest.approx(viscous, rel=0.05)
    assert fit.residual_rms_n < 0.5


def test_mass_from_a_force_driven_response() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(0, 0.3, 1e-3)
    force = 30.0 + 400.0 * t - 600.0 * t**2                 # a measured force rising then easing off
    true = identify.simulate_response(t, force, 7.3, 20.0, 15.0, x0=-0.2)
    measured = np.round((true + rng.normal(0, 2e-6, t.size)) / 1e-6) * 1e-6
    fit = identify.fit_mass(t, measured, force, 20.0, 15.0, mass_guess_kg=12.0)
    assert fit.mass_kg == pytest.approx(7.3, rel=0.02)
    assert fit.residual_rms_m < 1e-5


def test_noise_levels_ignore_a_slow_drift() -> None:
    rng = np.random.default_rng(5)
    n = 500
    position = 1e-6 * np.round(rng.normal(0, 2.0, n) + np.linspace(0, 50, n))
    pressures = {"a": 3e5 + rng.normal(0, 150.0, n) + np.linspace(0, 2e3, n)}
    noise = identify.noise_levels(position, pressures, 1e-6)
    assert noise.encoder_std_counts == pytest.approx(2.0, rel=0.15)
    assert noise.pressure_std_pa["a"] == pytest.approx(150.0, rel=0.15)


def test_mass_fit_from_a_piston_already_moving() -> None:
    # Little friction: the piston swings on its chambers' air springs and is still moving when the step starts.
    rng = np.random.default_rng(8)
    t = np.arange(0, 0.3, 1e-3)
    force = 55.0 - 300.0 * t
    true = identify.simulate_response(t, force, 10.0, 0.0, 15.0, x0=-0.367, v0=0.29)
    measured = np.round((true + rng.normal(0, 1e-6, t.size)) / 1e-6) * 1e-6
    fit = identify.fit_mass(t, measured, force, 0.0, 15.0, mass_guess_kg=10.0)
    assert fit.mass_kg == pytest.approx(10.0, rel=0.03)
    assert fit.residual_rms_m < 1e-5


def test_noise_of_a_piston_moving_from_the_start_is_not_its_motion() -> None:
    # Valve disabled, unequal chamber pressures, no friction: the piston accelerates away at once.
    rng = np.random.default_rng(9)
    t = np.arange(0, 0.5, 1e-3)
    position = 1e-6 * np.round((-0.5 + 1.2 * t**2) / 1e-6 + rng.normal(0, 2.0, t.size))
    pressures = {"a": 4.5e5 - 3e5 * t**2 + rng.normal(0, 150.0, t.size)}
    noise = identify.moving_noise_levels(position, pressures, 1e-6)
    assert noise.encoder_std_counts == pytest.approx(2.0, rel=0.15)
    assert noise.pressure_std_pa["a"] == pytest.approx(150.0, rel=0.15)
    assert identify.noise_levels(position, pressures, 1e-6).encoder_std_counts > 100   # a detrend counts the curve
