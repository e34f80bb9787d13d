"""valve: null offset and dead band from chamber A's pressure rate on the negative end stop; then the direction."""

from __future__ import annotations

import math

import numpy as np

from controllers.types import ValveLayout
from rig.commission import identify
from rig.commission.motions import ConstantOpening, FillChamberA, Staircase
from rig.commission.session import CommissionError, MotionRun, Session, net_force
from rig.commission.steps.common import (
    Plot,
    StepResult,
    areas,
    check,
    diagnose_direction,
    fmt,
    measured_pressure_noise_pa,
    move_to_stop,
    rounded,
    valve_model,
    wide_limits,
)
from rig.commission.steps.settings import Settings
from rig.config import RigConfig


def step_valve(session: Session, settings: Settings) -> StepResult:
    config = session.config
    result = StepResult("valve")
    max_spool = config.plant.valve.max_spool_m
    session.confirm(f"valve: the piston moves at {settings.approach_speed_mps * 1e3:.0f} mm/s to the negative end stop "
                    f"(at most {config.plant.stroke_m:g} m), then small spool steps hold it there, then it moves "
                    f"{settings.direction_travel_m * 1e3:.0f} mm positive")
    # Start from an unknown valve: the search must not lean on an earlier guess.
    session.replace_config(_with_valve(config, 0.0, 0.0))
    stop, run = move_to_stop(session, "valve", -1.0, settings, config.plant.stroke_m * (1 + settings.stroke_tolerance),
                             "approach")
    result.logs.append(str(run.log_path))
    dwell_samples = int(round((settings.valve_dwell_s - settings.valve_settle_s) / session.period_s))
    threshold = identify.rate_threshold(measured_pressure_noise_pa(config, settings), dwell_samples, session.period_s)
    reach = settings.valve_range * max_spool
    # Two 3-port valves: valve B fills chamber B meanwhile, so the piston stays on the stop while valve A's
    # edges are found (B mirroring A's levels would move it off at B's own edges and bend chamber A's rate).
    pin_b = reach if session.layout is not ValveLayout.FIVE_PORT else None
    up, run_up, upper = _upper_edge(session, settings, threshold, pin_b)
    down, run_down, lower = _lower_edge(session, settings, threshold, pin_b, upper)
    null_offset, band = identify.null_and_band(upper, lower)
    result.logs += [str(run_up.log_path), str(run_down.log_path)]
    # Direction: a small positive opening (beyond the band just found) must move the piston positive.
    session.replace_config(_with_valve(config, null_offset, band))
    moved, run_dir = _direction(session, settings, config)
    result.logs.append(str(run_dir.log_path))
    rows = [["upper edge (command)", fmt(upper * 1e3, "mm")], ["lower edge (command)", fmt(lower * 1e3, "mm")],
            ["null offset", fmt(null_offset * 1e3, "mm") + f" ({null_offset / max_spool * 100:+.2f} % of range)"],
            ["dead band", fmt(band * 1e3, "mm")], ["direction", f"positive command moved {moved * 1e3:+.1f} mm"]]
    result.tables.append(("null offset and dead band", ["quantity", "value"], rows))
    result.plots.append(Plot("null-offset search: chamber A pressure rate vs spool command", "command [mm]", "dpA/dt [bar/s]", [
        ("ascending", np.array([c for c, _ in up.rates]) * 1e3, np.array([r for _, r in up.rates]) / 1e5, "o-"),
        ("descending", np.array([c for c, _ in down.rates]) * 1e3, np.array([r for _, r in down.rates]) / 1e5, "s-"),
    ]))
    result.overlay = {"plant": {"valve": {"null_offset_m": rounded(null_offset), "dead_band_m": rounded(band)}}}
    result.measurements = {"upper_edge_m": upper, "lower_edge_m": lower, "rate_threshold_pas": threshold,
                           "negative_stop_m": stop, "direction_moved_m": moved,
                           "staircase": {"up": up.rates, "down": down.rates}}
    return result


def _upper_edge(session: Session, settings: Settings, threshold: float,
                pin_b: float | None) -> tuple[Staircase, MotionRun, float]:
    """Ascending staircase: the command where chamber A starts to fill (the band's upper edge)."""
    config = session.config
    max_spool = config.plant.valve.max_spool_m
    step = settings.valve_step * max_spool
    reach = settings.valve_range * max_spool
    levels = list(np.arange(-reach, reach + step / 2, step))
    up = Staircase(session.layout, levels, settings.valve_dwell_s, settings.valve_settle_s, threshold, +1.0,
                   b_command_m=pin_b)
    run = session.run_motion("valve", "null-up", up, soft_limits_m=wide_limits(config))
    check(run, "valve")
    upper = identify.band_edge(up.rates, +1.0, threshold) if up.completed else None
    if upper is not None and upper <= levels[1]:
        raise CommissionError(f"valve: chamber A fills already at {upper * 1e3:+.3f} mm, the staircase's start: the valve "
                              "is reversed, or its null offset lies beyond commissioning.settings.valve_range")
    if upper is None:
        # Chamber A filling on the staircase's negative commands and emptying on its positive ones.
        if (any(r < -threshold for _, r in up.rates[-settings.reversed_tail_levels:])
                or any(r > threshold for _, r in up.rates[:settings.reversed_head_levels])):
            raise CommissionError("valve: positive spool commands empty chamber A at the negative end stop: the valve is "
                                  "reversed; flip the valve's command sign (or swap its A and B ports)")
        raise CommissionError(f"valve: chamber A's pressure did not rise for commands up to {reach * 1e3:+.3f} mm: "
                              "no supply at the valve, or a null offset beyond commissioning.settings.valve_range")
    return up, run, upper


def _lower_edge(session: Session, settings: Settings, threshold: float, pin_b: float | None,
                upper: float) -> tuple[Staircase, MotionRun, float]:
    """Chamber A to mid pressure, then a descending staircase: where it starts to exhaust (the lower edge)."""
    config = session.config
    max_spool = config.plant.valve.max_spool_m
    step = settings.valve_step * max_spool
    reach = settings.valve_range * max_spool
    # Chamber A to mid pressure first: its exhaust flow (the lower edge) grows with its pressure.
    mid = 0.5 * (config.plant.supply_pa + config.plant.exhaust_pa)
    fill = FillChamberA(session.layout, upper + settings.fill_opening * max_spool, mid, timeout_s=settings.fill_timeout_s,
                        rest_command_m=upper - step, b_command_m=pin_b)
    check(session.run_motion("valve", "fill-a", fill, soft_limits_m=wide_limits(config)), "valve")
    levels = list(np.arange(upper - step, -reach - step / 2, -step))
    down = Staircase(session.layout, levels, settings.valve_dwell_s, settings.valve_settle_s, threshold, -1.0,
                     b_command_m=pin_b)
    run = session.run_motion("valve", "null-down", down, soft_limits_m=wide_limits(config))
    check(run, "valve")
    lower = identify.band_edge(down.rates, -1.0, threshold) if down.completed else None
    if lower is None:
        raise CommissionError(f"valve: chamber A did not exhaust for commands down to {-reach * 1e3:+.3f} mm")
    return down, run, lower


def _direction(session: Session, settings: Settings, configured: RigConfig) -> tuple[float, MotionRun]:
    """A small positive opening beyond the band must move the piston positive; returns how far and the run.

    A wrong way is diagnosed against the configured valve (`configured`), as the step found it."""
    config = session.config
    max_spool = config.plant.valve.max_spool_m
    check_motion = ConstantOpening(session.layout, valve_model(config), settings.direction_opening * max_spool,
                                   settings.direction_travel_m, timeout_s=settings.direction_timeout_s)
    run = session.run_motion("valve", "direction", check_motion, soft_limits_m=wide_limits(config))
    check(run, "valve")
    x = run.columns["position_m"]
    moved = float(x[np.isfinite(x)][-1] - x[np.isfinite(x)][0]) if np.isfinite(x).sum() > 1 else 0.0
    if check_motion.outcome == "timeout" or abs(moved) < settings.direction_min_travel * settings.direction_travel_m:
        force = net_force(run.columns, *areas(config))
        force = force[np.isfinite(force)]
        change = float(force[-1] - force[0]) if force.size > 1 else math.nan
        raise CommissionError(
            f"valve: a +{settings.direction_opening * max_spool * 1e3:.3f} mm opening changed the net pressure force by "
            f"{change:+.0f} N but the encoder moved {moved * 1e3:+.2f} mm: the encoder does not change (or the piston "
            "is blocked); valve safe")
    if moved < 0:
        raise CommissionError(f"valve: {diagnose_direction(run, +1.0, configured, settings)}")
    return moved, run


def _with_valve(config: RigConfig, null_offset: float, band: float) -> RigConfig:
    valve = config.plant.valve.model_copy(update={"null_offset_m": null_offset, "dead_band_m": band})
    return config.model_copy(update={"plant": config.plant.model_copy(update={"valve": valve})})
