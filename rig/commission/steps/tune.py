"""tune: candidate poles and friction compensations simulated on the identified plant; the best verified on the rig."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from logs.record import CycleRecord, LoopState
from rig.commission.session import CommissionError, Session
from rig.commission.steps.common import (
    Plot,
    StepResult,
    measured_pressure_noise_pa,
    merge_config,
    number,
    rounded,
)
from rig.commission.steps.settings import Settings
from rig.config import RigConfig


def verification_trajectory(config: RigConfig, settings: Settings | None = None) -> dict[str, Any]:
    """The paper's cosine (end to end in 2 s of a 4 s period) scaled to the calibrated soft limits."""
    settings = settings or Settings.from_config(config)
    lo, hi = config.safety.soft_limits_m
    half = 0.5 * (hi - lo)
    return {"kind": "cosine", "amplitude_m": rounded(settings.verify_amplitude * half, 4),
            "offset_m": rounded(0.5 * (lo + hi), 4), "period_s": settings.verify_period_s,
            "duration_s": settings.verify_duration_s, "hold_s": 0.0}


def step_tune(session: Session, settings: Settings) -> StepResult:
    config = session.config
    result = StepResult("tune")
    trajectory = verification_trajectory(config, settings)
    max_spool = config.plant.valve.max_spool_m
    candidates = _simulate_candidates(config, settings, trajectory)
    best = _choose(candidates, settings, session)
    pole = best["pole"]
    result.tables.append(("candidates (identified plant, simulated)",
                          ["pole [rad/s]", "friction comp.", "max |e| [mm]", "rms e [mm]", "peak |u| [% of max]",
                           f"saturated [% of time, |u| >= {settings.spool_headroom * 100:g} %]", "trip", "chosen"],
                          [[f"-{c['pole']:g} (x3)", c["friction_compensation"] or "off",
                            f"{c['max_error_m'] * 1e3:.2f}", f"{c['rms_error_m'] * 1e3:.2f}",
                            f"{c['peak_command_m'] / max_spool * 100:.0f}", f"{c['saturated'] * 100:.1f}",
                            c["trip"] or "none", "yes" if c is best else ""] for c in candidates]))
    overlay = {"controller": {"poles": [-pole] * 3, "friction_compensation": best["friction_compensation"]},
               "estimator": {"bandwidth_rad_s": rounded(settings.bandwidth_rad_s(pole, config.loop.period_s), 1)}}
    # Verification on the rig: approach the start, then the chosen controller on the scaled trajectory.
    start = trajectory["offset_m"] - trajectory["amplitude_m"]
    session.confirm(f"tune: the piston moves to {start:+.3f} m, then follows the paper's cosine "
                    f"{start:+.3f} -> {trajectory['offset_m'] + trajectory['amplitude_m']:+.3f} m in "
                    f"{trajectory['duration_s']:g} s with {config.controller.name}, poles -{pole:g}")
    # The verification run approaches its start itself, as rig run does (trajectory.approach).
    run = session.run_controller("tune", "verification", merge_config(config, {**overlay, "trajectory": trajectory}))
    c = run.columns
    running = np.isfinite(c["theta1_m"])
    error = (c["position_m"] - c["theta1_m"])[running]
    max_error = float(np.nanmax(np.abs(error))) if error.size else math.nan
    rms_error = float(np.sqrt(np.nanmean(error**2))) if error.size else math.nan
    result.tables.append(("verification on the rig", ["controller", "poles", "max |e| [mm]", "rms e [mm]", "trip"],
                          [[config.controller.name, f"-{pole:g} (x3)", f"{max_error * 1e3:.2f}", f"{rms_error * 1e3:.2f}",
                            run.trip or "none"]]))
    result.plots.append(Plot("verification: scaled paper trajectory", "t [s]", "x [mm]", [
        ("reference", c["t_s"], c["theta1_m"] * 1e3, "--"), ("measured", c["t_s"], c["position_m"] * 1e3, "-")]))
    result.logs.append(str(run.log_path))
    result.overlay = overlay
    result.measurements = {"candidates": candidates, "chosen_pole_rad_s": pole, "trajectory": trajectory,
                           "verification": {"max_error_m": max_error, "rms_error_m": rms_error, "trip": run.trip}}
    if run.trip is not None:
        raise CommissionError(f"tune: the verification run tripped, valve safe: {run.trip}")
    return result


def _simulate_candidates(config: RigConfig, settings: Settings, trajectory: dict[str, Any]) -> list[dict[str, Any]]:
    """Every pole with every compensation, simulated on the identified plant with the measured noise."""
    from rig.simulate import simulate

    noise = (measured_pressure_noise_pa(config, settings) if config.commissioning.get("sensors")
             else config.emulator.sensors.pressure_noise_pa)
    saturated_at = settings.spool_headroom * config.plant.valve.max_spool_m
    candidates = []
    for pole in settings.poles:
        for compensation in settings.compensations:
            outcome = simulate(_trial_config(config, settings, trajectory, pole, compensation, noise))
            s = outcome.summary
            running = [r for r in outcome.result.records if r.state == int(LoopState.RUN)]
            candidates.append({"pole": pole, "friction_compensation": compensation, "trip": outcome.trip,
                               "max_error_m": number(s.get("max_abs_error_m")), "rms_error_m": number(s.get("rms_error_m")),
                               "peak_command_m": _peak_command(running), "saturated": _saturated(running, saturated_at)})
    return candidates


def _peak_command(running: list[CycleRecord]) -> float:
    commands = [abs(u) for r in running for u in (r.command_a_m, r.command_b_m) if math.isfinite(u)]
    return max(commands) if commands else math.nan


def _saturated(running: list[CycleRecord], limit_m: float) -> float:
    """The share of the running cycles whose command (either valve's) is at or beyond limit_m.

    A share, not a peak: a breakaway kick (the paper's compensation opens the valve fully, the
    observer's friction estimate jumps) saturates a few cycles by design and says nothing of the
    tracking; a law that leans on its limit for long does, and is not one to propose."""
    if not running:
        return math.nan
    hits = sum(1 for r in running if abs(r.command_a_m) >= limit_m or abs(r.command_b_m) >= limit_m)
    return hits / len(running)


def _choose(candidates: list[dict[str, Any]], settings: Settings, session: Session) -> dict[str, Any]:
    """The best tracking (rms error) among the candidates without a trip that are saturated at most
    settings.saturated_max of their running time; none such: the least saturated, said so."""
    untripped = [c for c in candidates if c["trip"] is None and math.isfinite(c["rms_error_m"])]
    if not untripped:
        raise CommissionError("tune: no candidate pole tracks the scaled trajectory in simulation without a trip")
    fit = [c for c in untripped if c["saturated"] <= settings.saturated_max]
    if fit:
        return min(fit, key=lambda c: c["rms_error_m"])
    best = min(untripped, key=lambda c: (c["saturated"], c["rms_error_m"]))
    session.say(f"  note: every candidate's command is saturated more than {settings.saturated_max * 100:g} % of its "
                f"running time (commissioning.settings.saturated_max); the least saturated is proposed "
                f"({best['saturated'] * 100:.1f} %)")
    return best


def _trial_config(config: RigConfig, settings: Settings, trajectory: dict[str, Any], pole: float,
                  compensation: Any, noise_pa: float) -> RigConfig:
    overlay = {
        "controller": {"poles": [-pole] * 3, "friction_compensation": compensation},
        "estimator": {"bandwidth_rad_s": settings.bandwidth_rad_s(pole, config.loop.period_s)},
        "trajectory": trajectory,
        # From the stroke's centre, as the verification run will: rig run's approach is part of the trial.
        "plant": {"initial": {"position_m": trajectory["offset_m"], "velocity_mps": 0.0}},
        "simulate": {"sensors": "modelled"},
        "calibration": {"encoder_zero_counts": 0},
        "logging": {"enabled": False},
    }
    merged = merge_config(config, overlay)
    # The identified plant is the truth of this simulation: no emulator.plant, the measured noise.
    emulator = merged.emulator.model_copy(update={
        "plant": {}, "faults": type(merged.emulator.faults)(),
        "sensors": merged.emulator.sensors.model_copy(update={"encoder_zero_counts": 0, "pressure_noise_pa": noise_pa})})
    return merged.model_copy(update={"emulator": emulator})
