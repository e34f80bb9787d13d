"""The compiled integrator against scipy LSODA (rtol 1e-10) with the hybrid modes switched by events."""

from __future__ import annotations

import math

import numpy as np
import pytest
from plant_reference import ReferencePlant

from controllers.types import CylinderParams, ValveLayout
from plant_emulator import FrictionParams, Plant, PlantParams, PlantState, ValveParams, paper_initial_state

TOLERANCE_M = 1e-4
DT = 1e-3


def run_pair(params: PlantParams, initial: PlantState, law, steps: int):
    """Both plants under the same sample-and-hold law (each fed its own state); positions and modes."""
    plant, reference = Plant(params, initial), ReferencePlant(params, initial)
    x, x_ref, stops, stuck = [], [], set(), []
    for k in range(steps):
        s, r = plant.state, reference.state
        plant.advance(DT, law(k * DT, s))
        reference.advance(DT, law(k * DT, r))
        x.append(plant.state.x1)
        x_ref.append(reference.state.x1)
        stops.add(plant.state.at_stop)
        stuck.append(plant.state.stuck)
    return np.array(x), np.array(x_ref), stops, stuck, reference.events


def test_open_loop_with_friction_and_end_stop_matches_reference():
    params = PlantParams(friction=FrictionParams(static_n=45.0, coulomb_n=20.0))

    def law(t: float, _s: PlantState) -> tuple[float]:
        return (0.6e-3 if t < 1.2 else -0.6e-3 * math.sin(2.0 * math.pi * 0.8 * (t - 1.2)),)

    x, x_ref, stops, stuck, events = run_pair(params, paper_initial_state(), law, 2000)
    # The scenario must exercise what it claims: start stuck at -l/2, reach +l/2, several mode switches.
    assert stuck[0] and -1 in stops and 1 in stops and events >= 4
    assert np.max(np.abs(x - x_ref)) < TOLERANCE_M


def test_closed_loop_pd_matches_reference():
    params = PlantParams(friction=FrictionParams(static_n=30.0, coulomb_n=20.0))

    def law(t: float, s: PlantState) -> tuple[float]:
        theta = -0.5 * math.cos(0.5 * math.pi * t)
        theta_dot = 0.25 * math.pi * math.sin(0.5 * math.pi * t)
        return (0.03 * (theta - s.x1) + 0.003 * (theta_dot - s.x2),)

    x, x_ref, _, stuck, events = run_pair(params, paper_initial_state(), law, 2000)
    assert events >= 1 and any(stuck) and not all(stuck)
    assert abs(x[-1] - 0.5) < 0.05  # it did track to the end of the stroke
    assert np.max(np.abs(x - x_ref)) < TOLERANCE_M


def test_two_valves_with_lag_offset_and_position_dependent_friction_match_reference():
    params = PlantParams(
        cylinder=CylinderParams(layout=ValveLayout.TWO_THREE_PORT),
        friction=FrictionParams(static_profile=((-0.5, 60.0), (0.0, 20.0), (0.5, 40.0)),
                                coulomb_profile=((-0.3, 25.0), (0.3, 10.0))),
        valve=(ValveParams(time_constant_s=4e-3, null_offset_m=2e-5), ValveParams(time_constant_s=6e-3)),
    )

    def law(t: float, s: PlantState) -> tuple[float, float]:
        target = 0.3 * math.sin(math.pi * t)
        u = 0.02 * (target - s.x1) - 0.002 * s.x2
        return (u + 1e-4, -u + 1e-4)  # some common-mode pressurising on top of the differential command

    initial = PlantState(x1=0.0, x2=0.0, x3=3e5, x4=3e5, spool_m=(0.0, 0.0))
    x, x_ref, _, _, events = run_pair(params, initial, law, 1200)
    assert events >= 1 and np.ptp(x) > 0.2
    assert np.max(np.abs(x - x_ref)) < TOLERANCE_M


@pytest.mark.slow
def test_coarse_substep_still_within_tolerance_on_the_open_loop_case():
    params = PlantParams(friction=FrictionParams(static_n=45.0, coulomb_n=20.0))
    plant = Plant(params, paper_initial_state(), substep_s=1e-3)
    reference = ReferencePlant(params, paper_initial_state())
    worst = 0.0
    for k in range(2000):
        u = (1e-3 if (k // 500) % 2 == 0 else -1e-3,)
        plant.advance(DT, u)
        reference.advance(DT, u)
        worst = max(worst, abs(plant.state.x1 - reference.state.x1))
    assert worst < TOLERANCE_M
