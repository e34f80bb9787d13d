"""The observer compensation's modes: hold still on target, break away towards a moving reference."""

from __future__ import annotations

import dataclasses

import pytest

from controllers.feedback_linearisation import FeedbackLinearisation5Port, FeedbackLinearisationTwoValve
from controllers.observer import ForceObserver, ForceObserverParams
from controllers.observer_compensation import HoldParams, Mode, ObserverCompensation
from controllers.registry import ControllerSettings, build_controller
from controllers.types import CylinderParams, Reference, State, ValveLayout

C = CylinderParams()
C2 = dataclasses.replace(C, layout=ValveLayout.TWO_THREE_PORT)
T = 1e-3
HOLD = HoldParams(hold_window_m=5e-5, release_window_m=1e-4, rest_dwell_s=5e-3)
REST = Reference(0.0, 0.0, 0.0, 0.0)
BALANCED = (3.1e5, 3.0e5)         # some pneumatic force, held by static friction


def wrapper(cylinder: CylinderParams = C, hold: HoldParams = HOLD) -> ObserverCompensation:
    law = (FeedbackLinearisation5Port(cylinder) if cylinder.layout is ValveLayout.FIVE_PORT
           else FeedbackLinearisationTwoValve(cylinder))
    observer = ForceObserver(cylinder, ForceObserverParams(model="coulomb", static_n=45.0, coulomb_n=20.0))
    return ObserverCompensation(law, cylinder, observer, hold)


def run_at(w: ObserverCompensation, x1: float, reference: Reference, cycles: int = 20):
    return [w.update(n * T, State(x1, 0.0, *BALANCED), reference) for n in range(cycles)]


def test_at_rest_in_the_window_the_pneumatic_force_is_left_alone() -> None:
    w = wrapper()
    commands = run_at(w, 4e-5, REST)                # 40 um off, inside the 50 um window
    assert w.mode is Mode.HOLD
    # V = 0 at rest: the law asks no pressure change, so the valve stays (nearly) closed
    assert abs(commands[-1].spool_m[0]) < 1e-9
    tracking = wrapper(hold=dataclasses.replace(HOLD, enabled=False))
    assert abs(run_at(tracking, 4e-5, REST)[-1].spool_m[0]) > 1e-7   # the law alone integrates it


def test_out_of_the_window_at_rest_it_breaks_away_towards_the_target() -> None:
    w = wrapper()
    commands = run_at(w, 5e-4, REST)                 # 0.5 mm beyond the target
    assert w.mode is Mode.BREAKAWAY and commands[-1].breakaway
    assert commands[-1].spool_m[0] < 0.0             # force ramps towards -x


def test_a_reference_moving_away_breaks_away_one_coming_to_the_piston_does_not() -> None:
    away = wrapper()
    commands = run_at(away, -1e-5, Reference(0.0, 0.02, 0.0, 0.0))   # behind a reference moving +x
    assert commands[-1].breakaway and commands[-1].spool_m[0] > 0.0
    coming = wrapper()
    commands = run_at(coming, 1e-5, Reference(0.0, 0.02, 0.0, 0.0))  # ahead of it: wait
    assert not any(c.breakaway for c in commands)


def test_two_valves_ramp_with_both_spools() -> None:
    w = wrapper(C2)
    command = run_at(w, -1e-5, Reference(0.0, 0.02, 0.0, 0.0))[-1]
    assert command.breakaway and len(command.spool_m) == 2 and command.spool_m[0] > 0.0


def test_motion_after_a_breakaway_releases_the_ramp() -> None:
    w = wrapper()
    reference = Reference(0.0, 0.02, 0.0, 0.0)
    run_at(w, -1e-5, reference)
    assert w.mode is Mode.BREAKAWAY
    w.update(0.03, State(-5e-6, 0.0, *BALANCED), reference)           # the encoder moved
    assert w.mode is Mode.RELEASE


def test_registry_builds_the_observer_for_every_pressure_law_and_refuses_eq24() -> None:
    settings = ControllerSettings(friction_compensation="observer")
    for name, cylinder in (("eq16", C), ("eq19", C), ("eq17", C2), ("eq20", C2), ("pid", C), ("pid", C2)):
        assert isinstance(build_controller(name, cylinder, settings), ObserverCompensation)
    with pytest.raises(ValueError, match="pressures"):
        build_controller("eq24", C, settings)
    assert ControllerSettings(friction_compensation=True).friction_compensation == "paper"
    assert ControllerSettings(friction_compensation=False).friction_compensation == "off"
    with pytest.raises(ValueError, match="friction_compensation"):
        ControllerSettings(friction_compensation="kalman")
