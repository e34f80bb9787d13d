"""With the exact frictionless model, (16) and (17)-(18) reduce to e' = (A1 - B1 K) e."""

import dataclasses
import random

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from controllers.feedback_linearisation import (
    FeedbackLinearisation5Port,
    FeedbackLinearisationTwoValve,
    LinearisingParams,
    TwoValveParams,
)
from controllers.gains import companion_matrices
from controllers.registry import build_trajectory
from controllers.types import CylinderParams, State, ValveLayout

from .plant_rhs import closed_loop_rhs, rhs, valve_openings

FIVE = CylinderParams()
TWO = dataclasses.replace(FIVE, layout=ValveLayout.TWO_THREE_PORT)
GAINS = (3375.0, 675.0, 43.5)  # triple pole at -15 rad/s (READING.md)
TRAJECTORY = build_trajectory("cosine", cylinder=FIVE)
T_END = 1.99  # the cosine's acceleration jumps to 0 at t = 2 (hold), which is a new initial error


def _accel(c, x):
    return (-c.viscous_nspm * x[1] + c.area_a_m2 * x[2] - c.area_b_m2 * x[3]) / c.mass_kg


def _errors(c, sol_t, sol_y):
    e = []
    for t, x in zip(sol_t, sol_y.T, strict=True):
        r = TRAJECTORY.sample(t)
        e.append((x[0] - r.theta1, x[1] - r.theta2, _accel(c, x) - r.theta3))
    return np.array(e)


def _initial_state(c, e0=(0.0, 0.0, 0.0), pb=4.2e5):
    r = TRAJECTORY.sample(0.0)
    x1, x2 = r.theta1 + e0[0], r.theta2 + e0[1]
    target_accel = r.theta3 + e0[2]
    pa = (c.mass_kg * target_accel + c.viscous_nspm * x2 + c.area_b_m2 * pb) / c.area_a_m2
    return [x1, x2, pa, pb]


def _solve(c, law, x0):
    requested = []
    f = closed_loop_rhs(c, law, TRAJECTORY, log=requested)
    sol = solve_ivp(f, (0.0, T_END), x0, method="DOP853", rtol=1e-11, atol=[1e-12, 1e-12, 1e-5, 1e-5],
                    dense_output=False, t_eval=np.linspace(0.0, T_END, 200))
    assert sol.success, sol.message
    peak = max(max(abs(u) for u in r) for r in requested)
    assert peak < c.max_spool_m, "the valve saturated: the test would not check the linearisation"
    return sol


LAWS = [
    pytest.param(FIVE, lambda: FeedbackLinearisation5Port(FIVE, LinearisingParams(GAINS)), id="eq16"),
    pytest.param(TWO, lambda: FeedbackLinearisationTwoValve(TWO, TwoValveParams(GAINS, q=10.0, pb_set_pa=4.2e5)),
                 id="eq17-18"),
]


@pytest.mark.parametrize("cylinder, make_law", LAWS)
def test_zero_initial_error_stays_below_a_micrometre(cylinder, make_law):
    sol = _solve(cylinder, make_law(), _initial_state(cylinder))
    e = _errors(cylinder, sol.t, sol.y)
    assert np.max(np.abs(e[:, 0])) < 1e-6


@pytest.mark.parametrize("cylinder, make_law", LAWS)
def test_initial_error_follows_the_linear_error_dynamics(cylinder, make_law):
    e0 = np.array([2e-3, -0.01, 0.3])
    sol = _solve(cylinder, make_law(), _initial_state(cylinder, tuple(e0)))
    e = _errors(cylinder, sol.t, sol.y)
    a1, b1 = companion_matrices(cylinder.viscous_nspm / cylinder.mass_kg)
    closed = a1 - b1 @ np.array([GAINS])
    linear = np.array([expm(closed * t) @ e0 for t in sol.t])
    assert np.max(np.abs(e[:, 0])) > 1e-3  # the error is really there ...
    assert np.max(np.abs(e[:, 0] - linear[:, 0])) < 1e-8  # ... and evolves linearly
    assert np.max(np.abs(e[:, 1] - linear[:, 1])) < 1e-7


@pytest.mark.parametrize("pb_set", [0.0, 3.5e5])
def test_two_valve_derivation_by_the_chain_rule_at_random_states(pb_set):
    """z3' and z4' of the plant (z3 linear in x, so z' = dz/dx x' is exact) under (17)-(18)."""
    c = dataclasses.replace(TWO, max_spool_m=1.0)  # no saturation: check the algebra itself
    q = 7.0
    law = FeedbackLinearisationTwoValve(c, TwoValveParams(GAINS, q=q, pb_set_pa=pb_set))
    rng = random.Random(4)
    m, kf, aa, ab = c.mass_kg, c.viscous_nspm, c.area_a_m2, c.area_b_m2
    for _ in range(50):
        x = [rng.uniform(-0.45, 0.45), rng.uniform(-1.0, 1.0), rng.uniform(1.3e5, 5.7e5), rng.uniform(1.3e5, 5.7e5)]
        r = TRAJECTORY.sample(rng.uniform(0.0, 2.0))
        command = law.update(0.0, State(*x), r)
        dx = rhs(c, x, *valve_openings(c, command))
        z3 = _accel(c, x)
        z3_dot = (-kf * dx[1] + aa * dx[2] - ab * dx[3]) / m
        v2 = q * pb_set
        e = (x[0] - r.theta1, x[1] - r.theta2, z3 - r.theta3)
        v1 = r.omega - sum(k * ei for k, ei in zip(GAINS, e, strict=True)) + ab / m * v2
        assert z3_dot == pytest.approx(-kf / m * z3 + v1 - ab / m * v2, rel=1e-9, abs=1e-6)
        assert dx[3] == pytest.approx(-q * x[3] + v2, rel=1e-9, abs=1e-3)  # z4' = -q z4 + V2


def test_two_valve_stays_linear_while_valve_b_saturates():
    """The paper's V2 = 0 drives Pb towards 0: valve B saturates, z3 must not notice."""
    c = TWO
    law = FeedbackLinearisationTwoValve(c, TwoValveParams(GAINS, q=10.0, pb_set_pa=0.0))
    r = TRAJECTORY.sample(0.7)
    pb = 2.5e5
    pa = (c.mass_kg * (r.theta3 + 0.2) + c.viscous_nspm * r.theta2 + c.area_b_m2 * pb) / c.area_a_m2
    x = [r.theta1 + 1e-3, r.theta2 - 0.01, pa, pb]
    command = law.update(0.7, State(*x), r)
    assert command.spool_m[1] == -c.max_spool_m
    assert abs(command.spool_m[0]) < c.max_spool_m
    dx = rhs(c, x, *valve_openings(c, command))
    z3 = _accel(c, x)
    e = (x[0] - r.theta1, x[1] - r.theta2, z3 - r.theta3)
    z3_dot = (-c.viscous_nspm * dx[1] + c.area_a_m2 * dx[2] - c.area_b_m2 * dx[3]) / c.mass_kg
    expected = -c.viscous_nspm / c.mass_kg * z3 + r.omega - sum(k * ei for k, ei in zip(GAINS, e, strict=True))
    assert z3_dot == pytest.approx(expected, rel=1e-9)


def test_paper_case_eq16_sampled_at_1ms_meets_the_published_bound():
    """Fig. 2 conditions (x0 = (-0.5, 0, 4.5e5, 4.2e5)), 1 ms sample-and-hold: error < 6 mm."""
    from .plant_rhs import simulate_sampled
    law = FeedbackLinearisation5Port(FIVE, LinearisingParams(GAINS))
    t, x, _ = simulate_sampled(FIVE, law, TRAJECTORY, [-0.5, 0.0, 4.5e5, 4.2e5], 2.0, substeps=2)
    error = x[:, 0] - np.array([TRAJECTORY.sample(s).theta1 for s in t])
    assert np.max(np.abs(error)) < 6e-3
    assert np.max(np.abs(error)) > 1e-4  # the initial acceleration mismatch does show
