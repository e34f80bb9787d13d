"""Build a controller (or a trajectory) by name from one settings object."""

from __future__ import annotations

import math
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
from .observer import ForceObserver, ForceObserverParams, observer_bandwidth
from .observer_compensation import HOLD_WINDOW_M, HoldParams, ObserverCompensation
from .pid import PidParams, PvaController
from .pressure_free import PressureFree5Port, PressureFreeParams
from .trajectories import TRAJECTORY_KINDS, build_trajectory
from .types import Controller, CylinderParams

COMPENSATION_MODES = ("off", "paper", "observer")
SETTLE_RATIO = 4.0     # reference at rest: the position loop's poles this much faster than the tracking poles
RELEASE_RATIO = 2.5    # after a breakaway: the force loop this much faster than the observer (by measurement)
# The observer feeds a known force into the acceleration the laws feed back (the PVA's pressure
# feedback included); the pressure-free law (24) has neither an acceleration term nor pressures.
_OBSERVER_LAWS = ("feedback_linearisation_5port", "feedback_linearisation_two_valve", "simplified_5port",
                  "simplified_two_valve", "pid")

__all__ = ["ControllerSettings", "COMPENSATION_MODES", "build_controller", "build_trajectory", "build_estimator_for",
           "CONTROLLER_NAMES", "ALIASES", "TRAJECTORY_KINDS"]


@dataclass(frozen=True, slots=True)
class ControllerSettings:
    """Everything a controller may need besides the cylinder (SI units; poles in rad/s)."""

    poles: tuple[complex | float, ...] = (-15.0, -15.0, -15.0)
    # friction compensation: "off", "paper" (Section 6; True is its alias) or "observer"
    friction_compensation: bool | str = "off"
    friction: FrictionCompensationParams = field(default_factory=FrictionCompensationParams)
    observer: ForceObserverParams | None = None      # None: derived from the poles (observer_bandwidth)
    hold: HoldParams | None = None                   # None: derived (derived_hold), with these two:
    hold_window_m: float = HOLD_WINDOW_M
    hold_enabled: bool = True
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
        aliases: dict[object, str] = {True: "paper", False: "off"}
        mode = aliases.get(self.friction_compensation, self.friction_compensation)
        if mode not in COMPENSATION_MODES:
            raise ValueError(f"friction_compensation must be one of {', '.join(COMPENSATION_MODES)} "
                             f"(or true = paper), got {self.friction_compensation!r}")
        object.__setattr__(self, "friction_compensation", mode)
        if not isinstance(self.friction, FrictionCompensationParams):
            raise ValueError("settings.friction must be a FrictionCompensationParams")
        if not isinstance(self.pid, PidParams):
            raise ValueError("settings.pid must be a PidParams")
        if not (self.hold_window_m > 0.0 and math.isfinite(self.hold_window_m)):
            raise ValueError(f"hold_window_m must be a positive length, got {self.hold_window_m}")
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
    if settings.friction_compensation == "off":
        return law
    if settings.friction_compensation == "paper":
        return FrictionCompensation(law, cylinder, settings.friction, estimator=build_estimator_for(settings))
    if key not in _OBSERVER_LAWS:
        raise ValueError(f"friction compensation 'observer' needs a law that feeds back the measured "
                         f"pressures ({', '.join(_OBSERVER_LAWS)}), not {name!r}")
    observer = observer_params_for(settings)
    settle = gains_from_poles(tuple(SETTLE_RATIO * complex(p) for p in settings.poles),
                              cylinder.viscous_nspm / cylinder.mass_kg)
    hold = settings.hold or derived_hold(cylinder, settings, observer)
    return ObserverCompensation(law, cylinder, ForceObserver(cylinder, observer), hold, settle_gains=settle)


def derived_hold(cylinder: CylinderParams, settings: ControllerSettings,
                 observer: ForceObserverParams) -> HoldParams:
    """Holding and breakaway from the plant and the poles, nothing hand-tuned per rig:

    breakaway ramp: the cylinder's whole force range (Ps - Pe) A in the tracking loop's
    settling time 3/p (p the fastest tracking pole), ~2 kN/s on the paper's rig: fast
    against the reference, slow enough that the force overshoots breakaway by a few
    newtons in the couple of milliseconds the encoder needs to see the motion;
    release: RELEASE_RATIO x the observer bandwidth (the force follows what d^ says
    as fast as the observer can say it).
    """
    fastest = max(abs(complex(p)) for p in settings.poles)
    force_range = (cylinder.supply_pa - cylinder.exhaust_pa) * max(cylinder.area_a_m2, cylinder.area_b_m2)
    window = settings.hold_window_m
    return HoldParams(hold_window_m=window, release_window_m=2.0 * window, enabled=settings.hold_enabled,
                      breakaway_rate_nps=force_range * fastest / 3.0,
                      release_rate_per_s=RELEASE_RATIO * observer.bandwidth_rad_s)


def observer_params_for(settings: ControllerSettings) -> ForceObserverParams:
    """The settings' observer, or one whose bandwidth is derived from the tracking poles and the period."""
    if settings.observer is not None:
        return settings.observer
    period = settings.estimator.sample_period_s
    return ForceObserverParams(sample_period_s=period, bandwidth_rad_s=observer_bandwidth(settings.poles, period))
