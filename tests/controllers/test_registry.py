import dataclasses

import pytest

from controllers.estimator import EstimatorParams, SlidingPolyFit, TrackingObserver
from controllers.feedback_linearisation import (
    FeedbackLinearisation5Port,
    FeedbackLinearisationTwoValve,
    Simplified5Port,
    SimplifiedTwoValve,
)
from controllers.friction import FrictionCompensation, FrictionCompensationParams
from controllers.pid import PvaController
from controllers.pressure_free import PressureFree5Port
from controllers.registry import CONTROLLER_NAMES, ControllerSettings, build_controller, build_estimator_for
from controllers.types import CylinderParams, Reference, State, ValveLayout

FIVE = CylinderParams()
TWO = dataclasses.replace(FIVE, layout=ValveLayout.TWO_THREE_PORT)


@pytest.mark.parametrize("alias, name, cylinder, cls", [
    ("eq16", "feedback_linearisation_5port", FIVE, FeedbackLinearisation5Port),
    ("eq17", "feedback_linearisation_two_valve", TWO, FeedbackLinearisationTwoValve),
    ("eq19", "simplified_5port", FIVE, Simplified5Port),
    ("eq20", "simplified_two_valve", TWO, SimplifiedTwoValve),
    ("eq24", "pressure_free_5port", FIVE, PressureFree5Port),
    ("pva", "pid", FIVE, PvaController),
])
def test_aliases_and_names_build_the_same_law(alias, name, cylinder, cls):
    a, b = build_controller(alias, cylinder), build_controller(name, cylinder)
    assert type(a) is cls and type(b) is cls and a.layout is cylinder.layout
    state, ref = State(0.0, 0.1, 3.1e5, 3.0e5), Reference(0.001, 0.1, 0.2, 0.3)
    assert a.update(0.0, state, ref) == b.update(0.0, state, ref)


def test_poles_reach_the_gains():
    law = build_controller("eq16", FIVE, ControllerSettings(poles=(-15, -15, -15)))
    assert (law._k1, law._k2, law._k3) == pytest.approx((3375.0, 675.0, 43.5))
    law = build_controller("eq24", FIVE, ControllerSettings(poles=(-10, -10, -10)))
    assert (law._k1, law._k2) == pytest.approx((1000.0, 300.0))


def test_unknown_name_lists_the_valid_ones():
    with pytest.raises(ValueError) as info:
        build_controller("eq99", FIVE)
    for name in CONTROLLER_NAMES:
        assert name in str(info.value)


@pytest.mark.parametrize("name, cylinder", [("eq17", FIVE), ("eq20", FIVE), ("eq16", TWO), ("eq19", TWO),
                                            ("eq24", TWO)])
def test_layout_mismatch_is_refused(name, cylinder):
    with pytest.raises(ValueError, match="needs a"):
        build_controller(name, cylinder)


def test_friction_compensation_wraps_and_pid_follows_the_layout():
    law = build_controller("eq19", FIVE, ControllerSettings(friction_compensation=True, friction=FrictionCompensationParams(kappa=50.0)))
    assert isinstance(law, FrictionCompensation) and isinstance(law.inner, Simplified5Port)
    assert law.params.kappa == 50.0
    assert build_controller("pid", TWO).layout is ValveLayout.TWO_THREE_PORT


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="negative real part"):
        ControllerSettings(poles=(-1.0, 2.0, -3.0))
    with pytest.raises(ValueError, match="contain 1"):
        ControllerSettings(friction=FrictionCompensationParams(correction_max=0.5))
    with pytest.raises(ValueError, match="q: must be greater than 0"):
        build_controller("eq17", TWO, ControllerSettings(law_params={"eq17": {"q": 0.0}}))
    with pytest.raises(ValueError, match="mu: must be less than or equal to 1"):
        build_controller("eq24", FIVE, ControllerSettings(law_params={"eq24": {"mu": 1.5}}))
    with pytest.raises(ValueError, match="eq24.q: not a parameter of eq24"):
        build_controller("eq24", FIVE, ControllerSettings(law_params={"eq24": {"q": 5.0}}))
    with pytest.raises(ValueError, match="law_params: eq99 is no law's key"):
        ControllerSettings(law_params={"eq99": {}})
    with pytest.raises(ValueError, match="unknown estimator"):
        EstimatorParams(kind="kalman")


def test_estimator_choice():
    assert isinstance(build_estimator_for(ControllerSettings()), TrackingObserver)
    settings = ControllerSettings(estimator=EstimatorParams(kind="polyfit", window=21))
    assert isinstance(build_estimator_for(settings), SlidingPolyFit)
