"""Build a controller (or a trajectory) by name from one settings object."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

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
from .params import parameters
from .pid import PidParams, PvaController, pid_bandwidth
from .pressure_free import PressureFree5Port, PressureFreeParams
from .trajectories import TRAJECTORY_KINDS, build_trajectory
from .types import Controller, CylinderParams

COMPENSATION_MODES = ("off", "paper", "observer")
SETTLE_RATIO = 4.0     # reference at rest: the position loop's poles this much faster than the tracking poles
RELEASE_RATIO = 2.5    # after a breakaway: the force loop this much faster than the observer (by measurement)

__all__ = ["ControllerSettings", "COMPENSATION_MODES", "build_controller", "build_trajectory", "build_estimator_for",
           "CONTROLLER_NAMES", "LAWS", "Law", "law_named", "TRAJECTORY_KINDS"]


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
    # each law's own parameters by its key (Law.key: eq24 -> {"mu": 0.8}); a law not named gets its defaults
    law_params: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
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
        if not (self.hold_window_m > 0.0 and math.isfinite(self.hold_window_m)):
            raise ValueError(f"hold_window_m must be a positive length, got {self.hold_window_m}")
        if not isinstance(self.estimator, EstimatorParams):
            raise ValueError("settings.estimator must be an EstimatorParams")
        unknown = sorted(set(self.law_params) - set(LAWS))
        if unknown:
            raise ValueError(f"law_params: {', '.join(unknown)} is no law's key; the keys are {', '.join(LAWS)}")


Builder = Callable[[CylinderParams, ControllerSettings, Mapping[str, Any]], Controller]


@dataclass(frozen=True, slots=True)
class Law:
    """One control law: its key (the name a config writes, and its section controller.<key>.*), how to
    build it, and its own parameter dataclass (its `param()` fields are the section's keys)."""

    key: str
    build: Builder                        # (cylinder, settings, the law's own parameters as given) -> law
    params: type | None = None            # None: the law has no parameters of its own
    names: tuple[str, ...] = ()           # other names it answers to
    feeds_back_pressures: bool = False    # the observer compensation needs a law that does
    summary: str = ""


def _gains(cylinder: CylinderParams, settings: ControllerSettings) -> tuple[float, float, float]:
    return gains_from_poles(settings.poles, cylinder.viscous_nspm / cylinder.mass_kg)


def _eq16(cylinder: CylinderParams, settings: ControllerSettings, params: Mapping[str, Any]) -> Controller:
    return FeedbackLinearisation5Port(cylinder, LinearisingParams(_gains(cylinder, settings)))


def _eq19(cylinder: CylinderParams, settings: ControllerSettings, params: Mapping[str, Any]) -> Controller:
    return Simplified5Port(cylinder, LinearisingParams(_gains(cylinder, settings)))


def _eq17(cylinder: CylinderParams, settings: ControllerSettings, params: Mapping[str, Any]) -> Controller:
    return FeedbackLinearisationTwoValve(cylinder, TwoValveParams(_gains(cylinder, settings), **params))


def _eq20(cylinder: CylinderParams, settings: ControllerSettings, params: Mapping[str, Any]) -> Controller:
    return SimplifiedTwoValve(cylinder, TwoValveParams(_gains(cylinder, settings), **params))


def _eq24(cylinder: CylinderParams, settings: ControllerSettings, params: Mapping[str, Any]) -> Controller:
    return PressureFree5Port(cylinder, PressureFreeParams(_gains(cylinder, settings), **params))


def _pid(cylinder: CylinderParams, settings: ControllerSettings, params: Mapping[str, Any]) -> Controller:
    pid = PidParams(**params)
    if pid.bandwidth_rad_s is None:
        pid = replace(pid, bandwidth_rad_s=pid_bandwidth(settings.poles))
    return PvaController(cylinder, pid)


# Every law, once. A new law: its module (the law and its parameter dataclass) and one row here.
# The observer feeds a known force into the acceleration the laws feed back (the PVA's pressure
# feedback included); the pressure-free law (24) has neither an acceleration term nor pressures.
LAWS: dict[str, Law] = {law.key: law for law in (
    Law("eq16", _eq16, names=("feedback_linearisation_5port",), feeds_back_pressures=True,
        summary="(16): feedback linearisation, one 5-port valve"),
    Law("eq17", _eq17, TwoValveParams, names=("feedback_linearisation_two_valve",), feeds_back_pressures=True,
        summary="(17)-(18): feedback linearisation, two 3-port valves"),
    Law("eq19", _eq19, names=("simplified_5port",), feeds_back_pressures=True,
        summary="(19): the simplified law, one 5-port valve"),
    Law("eq20", _eq20, TwoValveParams, names=("simplified_two_valve",), feeds_back_pressures=True,
        summary="(20)-(21): the simplified law, two 3-port valves"),
    Law("eq24", _eq24, PressureFreeParams, names=("pressure_free_5port",),
        summary="(24): pressure-free, one 5-port valve"),
    Law("pid", _pid, PidParams, names=("pva",), feeds_back_pressures=True,
        summary="the PVA baseline (PID + state feedback)"),
)}
_BY_NAME: dict[str, Law] = {name: law for law in LAWS.values() for name in (law.key, *law.names)}
CONTROLLER_NAMES: tuple[str, ...] = tuple(_BY_NAME)


def law_named(name: str) -> Law | None:
    """The law a controller.name means (its key or one of its other names), else None."""
    return _BY_NAME.get(name)


def build_estimator_for(settings: ControllerSettings) -> TrackingObserver | SlidingPolyFit:
    """The velocity/acceleration estimator the settings choose (the rig's state estimation uses it too)."""
    return build_estimator(settings.estimator)


def build_controller(name: str, cylinder: CylinderParams,
                     settings: ControllerSettings | None = None) -> Controller:
    """A controller by descriptive name or paper alias, optionally wrapped in the friction compensation."""
    settings = settings or ControllerSettings()
    entry = law_named(name)
    if entry is None:
        raise ValueError(f"unknown controller {name!r}; valid names: {', '.join(CONTROLLER_NAMES)}")
    params = settings.law_params.get(entry.key, {})
    own = {p.name for p in parameters(entry.params)} if entry.params is not None else set()
    for key in params:
        if key not in own:
            raise ValueError(f"{entry.key}.{key}: not a parameter of {entry.key} "
                             f"({', '.join(sorted(own)) or 'it has none'})")
    law = entry.build(cylinder, settings, params)
    if settings.friction_compensation == "off":
        return law
    if settings.friction_compensation == "paper":
        return FrictionCompensation(law, cylinder, settings.friction, estimator=build_estimator_for(settings))
    if not entry.feeds_back_pressures:
        pressures = ", ".join(k for k, entry in LAWS.items() if entry.feeds_back_pressures)
        raise ValueError(f"friction compensation 'observer' needs a law that feeds back the measured "
                         f"pressures ({pressures}), not {name!r}")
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
