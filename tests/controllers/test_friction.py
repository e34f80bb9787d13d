import dataclasses
import math

import pytest

from controllers.feedback_linearisation import FeedbackLinearisation5Port, FeedbackLinearisationTwoValve
from controllers.friction import FrictionCompensation, FrictionCompensationParams
from controllers.pressure_free import PressureFree5Port
from controllers.types import CylinderParams, Reference, State, ValveLayout

C = CylinderParams()
C2 = dataclasses.replace(C, layout=ValveLayout.TWO_THREE_PORT)
P = FrictionCompensationParams(kappa=100.0, x1max_m=0.5, accel_threshold_mps2=0.1, correction_min=0.2,
                               correction_max=2.5, stuck_dwell_s=2e-3)


def model_acceleration(s):
    return (-C.viscous_nspm * s.x2 + C.area_a_m2 * s.x3 - C.area_b_m2 * s.x4) / C.mass_kg


def _run_at_rest(wrapper, reference, cycles=6, x1=0.0):
    commands = []
    for n in range(cycles):
        commands.append(wrapper.update(n * 1e-3, State(x1, 0.0, 3.0e5, 3.0e5, 0.0), reference))
    return commands


@pytest.mark.parametrize("theta1, sign", [(0.001, 1.0), (-0.001, -1.0)])
def test_breakaway_opens_fully_towards_the_position_error(theta1, sign):
    wrapper = FrictionCompensation(FeedbackLinearisation5Port(C), C, P)
    commands = _run_at_rest(wrapper, Reference(theta1, 0.0, 0.0, 0.0))
    assert not commands[0].breakaway and not commands[1].breakaway  # dwell not yet over
    assert all(c.breakaway and c.spool_m == (sign * C.max_spool_m,) for c in commands[2:])


def test_breakaway_uses_reference_velocity_when_the_error_is_tiny_and_releases_when_moving():
    wrapper = FrictionCompensation(PressureFree5Port(C), C, P)
    commands = _run_at_rest(wrapper, Reference(0.0, -0.01, 0.0, 0.0))
    assert commands[-1].breakaway and commands[-1].spool_m == (-C.max_spool_m,)
    moving = wrapper.update(0.01, State(0.0, -0.02, 3.0e5, 3.0e5, 0.0), Reference(0.0, -0.01, 0.0, 0.0))
    assert not moving.breakaway


def test_no_breakaway_when_holding_on_target_or_when_creeping():
    wrapper = FrictionCompensation(FeedbackLinearisation5Port(C), C, P)
    assert not any(c.breakaway for c in _run_at_rest(wrapper, Reference(0.0, 0.0, 0.0, 0.0), cycles=10))
    wrapper.reset()
    # velocity reads ~0 but the encoder shows motion: not stuck
    commands = [wrapper.update(n * 1e-3, State(n * 3e-5, 0.0, 3e5, 3e5, 0.0), Reference(0.01, 0, 0, 0))
                for n in range(10)]
    assert not any(c.breakaway for c in commands)


def test_two_valve_breakaway_fills_one_chamber_and_exhausts_the_other():
    wrapper = FrictionCompensation(FeedbackLinearisationTwoValve(C2), C2, P)
    command = _run_at_rest(wrapper, Reference(0.01, 0.0, 0.0, 0.0))[-1]
    assert command.breakaway and command.spool_m == (C2.max_spool_m, -C2.max_spool_m)


MOVING = State(0.1, 0.3, 3.2e5, 3.0e5)


def test_pass_through_when_measured_equals_model_acceleration():
    inner = FeedbackLinearisation5Port(C)
    wrapper = FrictionCompensation(FeedbackLinearisation5Port(C), C, P)
    state = dataclasses.replace(MOVING, a=model_acceleration(MOVING))
    ref = Reference(0.11, 0.3, 1.0, 0.0)
    command = wrapper.update(0.0, state, ref)
    assert command.correction == pytest.approx(1.0) and not command.breakaway
    assert command.spool_m == pytest.approx(inner.update(0.0, state, ref).spool_m)


def test_multiplier_formula_and_sign():
    wrapper = FrictionCompensation(FeedbackLinearisation5Port(C), C, P)
    a_hat = model_acceleration(MOVING)
    assert a_hat > 0.1
    a_meas = a_hat - 0.5  # friction slows the piston
    ref = Reference(0.1005, 0.3, 1.0, 0.0)  # lagging: e1 = x1 - theta1 < 0
    e1 = MOVING.x1 - ref.theta1
    expected = 1.0 + 100.0 * ((a_meas - a_hat) / abs(a_hat)) * e1 / 0.5
    assert expected > 1.0  # lagging against friction must push harder
    inner = FeedbackLinearisation5Port(C)
    state = dataclasses.replace(MOVING, a=a_meas)
    command = wrapper.update(0.0, state, ref)
    assert command.correction == pytest.approx(expected)
    u = inner.update(0.0, state, ref).spool_m[0]
    assert command.spool_m[0] == pytest.approx(max(-C.max_spool_m, min(C.max_spool_m, u * expected)))


def test_negative_model_acceleration_divides_by_its_magnitude():
    wrapper = FrictionCompensation(FeedbackLinearisation5Port(C), C, P)
    state = State(0.1, 0.3, 3.0e5, 3.1e5)
    a_hat = model_acceleration(state)
    assert a_hat < -0.1
    state = dataclasses.replace(state, a=a_hat - 0.2)
    expected = 1.0 + 200.0 * (-0.2 / abs(a_hat)) * (0.1 - 0.1004)
    assert wrapper.multiplier(state, 0.1 - 0.1004, state.a) == pytest.approx(expected)


def test_correction_is_zero_for_small_model_acceleration_and_without_pressures():
    wrapper = FrictionCompensation(FeedbackLinearisation5Port(C), C, P)
    tiny = State(0.1, 0.0, 3.0e5, 3.0e5 + 500.0, a=3.0)  # |a^| = 0.04 < 0.1
    assert abs(model_acceleration(tiny)) < 0.1
    assert wrapper.multiplier(tiny, -0.01, 3.0) == 1.0
    no_pressures = State(0.1, 0.3, math.nan, math.nan, a=3.0)
    assert wrapper.multiplier(no_pressures, -0.01, 3.0) == 1.0
    assert wrapper.multiplier(MOVING, -0.01, math.nan) == 1.0


def test_multiplier_is_clipped():
    wrapper = FrictionCompensation(FeedbackLinearisation5Port(C), C, P)
    a_hat = model_acceleration(MOVING)
    assert wrapper.multiplier(MOVING, -0.1, a_hat - 10.0) == 2.5
    assert wrapper.multiplier(MOVING, 0.1, a_hat - 10.0) == 0.2


def test_estimator_supplies_the_acceleration_when_the_state_has_none():
    from controllers.estimator import TrackingObserver
    wrapper = FrictionCompensation(FeedbackLinearisation5Port(C), C, P, estimator=TrackingObserver())
    wrapper.reset()
    a_true = 2.0
    for n in range(400):  # constant acceleration from rest, quantised to 1 um
        t = n * 1e-3
        x1 = round((0.5 * a_true * t * t) / 1e-6) * 1e-6
        command = wrapper.update(t, State(x1, a_true * t, 3.2e5, 3.0e5), Reference(x1 + 1e-3, a_true * t, 1.0, 0.0))
    a_hat = model_acceleration(State(0, a_true * 0.399, 3.2e5, 3.0e5))
    expected = 1.0 + 200.0 * (a_true - a_hat) / abs(a_hat) * (-1e-3)
    assert command.correction == pytest.approx(expected, rel=0.02)


def test_bad_parameters():
    with pytest.raises(ValueError, match="contain 1"):
        FrictionCompensationParams(correction_min=1.5)
    with pytest.raises(ValueError, match="x1max_m"):
        FrictionCompensationParams(x1max_m=0.0)
    with pytest.raises(ValueError, match="cylinder"):
        FrictionCompensation(FeedbackLinearisation5Port(C), C2, P)
