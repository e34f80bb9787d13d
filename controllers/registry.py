"""Build a controller (or a trajectory) by name from one settings object."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from .estimator import EstimatorParams, SlidingPolyFit, TrackingObserver, build_estimator
from .feedback_linearisation import (
    FeedbackLinearisation5Port,
    FeedbackLinearisationTwoValve,
    LinearisingParams,
    Simplified5Port,
    SimplifiedTwoValve,
    TwoValveParams,
)
from .friction import FrictionCompensation, FrictionCompensationParams
from .gains import gains_from_poles, validate_poles
from .pid import PidParams, PvaController
from .pressure_free import PressureFree5Port, PressureFreeParams
from .trajectories import TRAJECTORY_KINDS, build_trajectory
from .types import Controller, CylinderParams

__all__ = ["ControllerSettings", "build_controller", "build_trajectory", "build_estimator_for",
           "CONTROLLER_NAMES", "ALIASES", "TRAJECTORY_KINDS"]


@dataclass(frozen=True, slots=True)
class ControllerSettings:
    """Everything a controller may need besides the cylinder (SI units; poles in rad/s)."""

    poles: tuple[complex | float, ...] = (-15.0, -15.0, -15.0)
    # Section 6 friction compensation
    friction_compensation: bool = False
    friction: FrictionCompensationParams = field(default_factory=FrictionCompensationParams)
    # simplified and pressure-free laws
    f_mean: float = 0.75
    mu: float = 0.75
    eta: float = 0.70
    # two-valve laws
    q: float = 10.0
    pb_set_pa: float = 3.5e5
    # baseline and estimation
    pid: PidParams = field(default_factory=PidParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)

    def __post_init__(self) -> None:
        validate_poles(self.poles)
        if not isinstance(self.friction, FrictionCompensationParams):
            raise ValueError("settings.friction must be a FrictionCompensationParams")
        if not isinstance(self.pid, PidParams):
            raise ValueError("settings.pid must be a PidParams")
        if not isinstance(self.estimator, EstimatorParams):
            raise ValueError("settings.estimator must be an EstimatorParams")


def _gains(cylinder: CylinderParams, settings: ControllerSettings) -> tuple[float, float, float]:
    return gains_from_poles(settings.poles, cylinder.viscous_nspm / cylinder.mass_kg)


def _eq16(cylinder: CylinderParams, settings: ControllerSettings) -> Controller:
    return FeedbackLinearisation5Port(cylinder, LinearisingParams(_gains(cylinder, settings), settings.f_mean))


def _eq19(cylinder: CylinderParams, settings: ControllerSettings) -> Controller:
    return Simplified5Port(cylinder, LinearisingParams(_gains(cylinder, settings), settings.f_mean))


def _two_valve_params(cylinder: CylinderParams, settings: ControllerSettings) -> TwoValveParams:
    return TwoValveParams(_gains(cylinder, settings), settings.f_mean, settings.q, settings.pb_set_pa)


def _eq17(cylinder: CylinderParams, settings: ControllerSettings) -> Controller:
    return FeedbackLinearisationTwoValve(cylinder, _two_valve_params(cylinder, settings))


def _eq20(cylinder: CylinderParams, settings: ControllerSettings) -> Controller:
    return SimplifiedTwoValve(cylinder, _two_valve_params(cylinder, settings))


def _eq24(cylinder: CylinderParams, settings: ControllerSettings) -> Controller:
    return PressureFree5Port(
        cylinder, PressureFreeParams(_gains(cylinder, settings), settings.mu, settings.eta, settings.f_mean))


def _pid(cylinder: CylinderParams, settings: ControllerSettings) -> Controller:
    return PvaController(cylinder, settings.pid)


_BUILDERS: dict[str, Callable[[CylinderParams, ControllerSettings], Controller]] = {
    "feedback_linearisation_5port": _eq16,
    "feedback_linearisation_two_valve": _eq17,
    "simplified_5port": _eq19,
    "simplified_two_valve": _eq20,
    "pressure_free_5port": _eq24,
    "pid": _pid,
}
ALIASES: dict[str, str] = {
    "eq16": "feedback_linearisation_5port",
    "eq17": "feedback_linearisation_two_valve",   # the pair (17)-(18)
    "eq19": "simplified_5port",
    "eq20": "simplified_two_valve",               # the pair (20)-(21)
    "eq24": "pressure_free_5port",
    "pva": "pid",
}
CONTROLLER_NAMES: tuple[str, ...] = tuple(_BUILDERS) + tuple(ALIASES)


def build_estimator_for(settings: ControllerSettings) -> TrackingObserver | SlidingPolyFit:
    """The velocity/acceleration estimator the settings choose (the rig's state estimation uses it too)."""
    return build_estimator(settings.estimator)


def build_controller(name: str, cylinder: CylinderParams,
                     settings: ControllerSettings | None = None) -> Controller:
    """A controller by descriptive name or paper alias, optionally wrapped in the friction compensation."""
    settings = settings or ControllerSettings()
    key = ALIASES.get(name, name)
    builder = _BUILDERS.get(key)
    if builder is None:
        raise ValueError(f"unknown controller {name!r}; valid names: {', '.join(CONTROLLER_NAMES)}")
    law = builder(cylinder, settings)
    if not settings.friction_compensation:
        return law
    return FrictionCompensation(law, cylinder, settings.friction, estimator=build_estimator_for(settings))
