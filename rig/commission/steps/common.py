"""What the steps share: their result, the plant facts they read, the moves between tests, formatting."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rig import build
from rig.commission.motions import Ramp, ValveModel
from rig.commission.session import CommissionError, MotionRun, Session
from rig.commission.steps.settings import Settings
from rig.config import RigConfig


@dataclass
class Plot:
    title: str
    xlabel: str
    ylabel: str
    series: list[tuple[str, np.ndarray, np.ndarray, str]]   # (label, x, y, matplotlib style)


@dataclass
class StepResult:
    name: str
    overlay: dict[str, Any] = field(default_factory=dict)
    measurements: dict[str, Any] = field(default_factory=dict)
    tables: list[tuple[str, list[str], list[list[Any]]]] = field(default_factory=list)
    plots: list[Plot] = field(default_factory=list)
    logs: list[str] = field(default_factory=list)


# ------------------------------------------------------------------ plant facts


def valve_model(config: RigConfig) -> ValveModel:
    v = config.plant.valve
    return ValveModel(v.null_offset_m, v.dead_band_m, v.max_spool_m)


def areas(config: RigConfig) -> tuple[float, float]:
    c = build.cylinder_params(config.plant)
    return c.area_a_m2, c.area_b_m2


def wide_limits(config: RigConfig) -> tuple[float, float]:
    """Before the zero is known the soft limits are a stroke and a half either way of the encoder's zero."""
    reach = 1.5 * config.plant.stroke_m
    return (-reach, reach)


def calibrated_limits(config: RigConfig) -> tuple[float, float]:
    lo, hi = config.safety.soft_limits_m
    return (lo, hi)


def measured_pressure_noise_pa(config: RigConfig, settings: Settings) -> float:
    """The larger chamber noise the sensors step measured (its default before that step ran)."""
    measured = config.commissioning.get("sensors", {}).get("pressure_noise_pa", {})
    values = [v for k, v in measured.items() if k in ("a", "b") and isinstance(v, (int, float)) and math.isfinite(v)]
    return max(values) if values else settings.default_pressure_noise_pa


def measured_encoder_noise_counts(config: RigConfig) -> float:
    value = config.commissioning.get("sensors", {}).get("encoder_noise_counts", 0.0)
    return value if isinstance(value, (int, float)) and math.isfinite(value) else 0.0


def merge_config(config: RigConfig, overlay: dict[str, Any]) -> RigConfig:
    from rig.config import _deep_merge, _validate

    return _validate(RigConfig, _deep_merge(config.model_dump(), overlay))


# ------------------------------------------------------------------ moves


def check(run: MotionRun, step: str) -> None:
    if run.trip is not None:
        raise CommissionError(f"{step}: stopped by safety, valve safe: {run.trip}")


def diagnose_direction(run: MotionRun, commanded_sign: float, config: RigConfig, settings: Settings) -> str:
    """Which sign is wrong when the piston went the wrong way, from the physics of the run itself.

    Valve: the net pressure force must rise while the valve opens positive (beyond its null):
    the sum of opening times force rate is positive. Encoder: the pressure force does positive
    work on a moving piston (friction only takes energy), so the sum of force times measured
    velocity is positive unless the encoder counts the other way.
    """
    c = run.columns
    area_a, area_b = areas(config)
    force = area_a * c["pressure_a_pa"] - area_b * c["pressure_b_pa"]
    opening = c["sent_a_m"] + config.plant.valve.null_offset_m
    v = c["velocity_mps"]
    ok = np.isfinite(force) & np.isfinite(opening) & np.isfinite(v)
    force, opening, v = force[ok], opening[ok], v[ok]
    if force.size < settings.diagnosis_min_samples:
        return "too few measurements to say whether the valve or the encoder is reversed"
    force_rate = np.gradient(force)
    valve_response = float(np.sum(opening * force_rate))
    power = float(np.sum(force * v))
    if valve_response < 0:
        return ("a positive spool command lowers the net pressure force (chamber A empties, B fills): the valve is "
                "reversed; flip the valve's command sign (or swap its A and B ports)")
    if power < 0:
        return ("the net pressure force pushes against the measured motion: the encoder counts the other way; "
                "flip the encoder's counting direction")
    return (f"commanded {'positive' if commanded_sign > 0 else 'negative'}, the piston moved the other way "
            "with valve and encoder signs consistent: check for an external load or a blocked port")


def ramp(session: Session, settings: Settings, speed_mps: float, duration_s: float, **kwargs) -> Ramp:
    """A velocity-controlled move (the commissioning's own PI on velocity, stopping at end stops)."""
    config = session.config
    area_a, area_b = areas(config)
    stop_force = settings.stop_force * area_a * (config.plant.supply_pa - config.plant.exhaust_pa)
    max_spool = config.plant.valve.max_spool_m
    return Ramp(session.layout, valve_model(config), speed_mps, duration_s, (area_a, area_b), stop_force,
                kp=settings.move_kp * max_spool, ki=settings.move_ki * max_spool,
                opening_limit_m=settings.move_opening_limit * max_spool, **kwargs)


def move_to_stop(session: Session, step: str, direction: float, settings: Settings,
                 max_travel_m: float, label: str) -> tuple[float, MotionRun]:
    """Approach an end stop at approach speed; returns where the piston stalled and the run."""
    config = session.config
    duration = max_travel_m / settings.approach_speed_mps * settings.approach_time_factor + settings.approach_time_extra_s
    motion = ramp(session, settings, settings.approach_speed_mps, duration, direction=direction,
                  max_travel_m=max_travel_m)
    run = session.run_motion(step, label, motion, soft_limits_m=wide_limits(config))
    check(run, step)
    side = "negative" if direction < 0 else "positive"
    if motion.outcome == "reversed":
        raise CommissionError(f"{step}: commanded towards the {side} end, the piston went the other way: "
                              f"{diagnose_direction(run, direction, config, settings)}")
    if motion.outcome == "travel":
        raise CommissionError(
            f"{step}: no {side} end stop within {max_travel_m:.3f} m of travel (plant.stroke_m = "
            f"{config.plant.stroke_m:g} m): the cylinder is longer than configured, or the encoder scale is wrong; "
            "valve safe")
    if not motion.finished or math.isnan(motion.stall_position_m):
        raise CommissionError(f"{step}: the {side} end stop was not reached within {motion.duration_s:.0f} s")
    return motion.stall_position_m, run


def move_to(session: Session, step: str, settings: Settings, target_m: float, speed_mps: float, label: str,
            limits: tuple[float, float] | None = None, braking_mps2: float | None = None) -> MotionRun:
    """A positioning move to target_m at speed_mps (braking at move_braking_mps2 unless given)."""
    config = session.config
    distance = abs(target_m) + config.plant.stroke_m
    braking = settings.move_braking_mps2 if braking_mps2 is None else braking_mps2
    motion = ramp(session, settings, speed_mps, distance / speed_mps + settings.move_time_extra_s,
                  target_m=target_m, accel_mps2=braking)
    run = session.run_motion(step, label, motion, soft_limits_m=limits)
    check(run, step)
    if motion.outcome == "reversed":
        raise CommissionError(f"{step}: moving to {target_m:+.3f} m the piston went the other way: "
                              f"{diagnose_direction(run, math.copysign(1.0, target_m), config, settings)}")
    return run


# ------------------------------------------------------------------ formatting


def rounded(value: float, digits: int = 9) -> float:
    return float(round(value, digits))


def number(value: Any) -> float:
    """A summary figure as a float (nan when the run never got that far)."""
    return float(value) if isinstance(value, (int, float)) else math.nan


def fmt(value: float, unit: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value:.4g} {unit}"
