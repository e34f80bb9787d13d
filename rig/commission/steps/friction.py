"""friction: breakaway (static) at a few positions, Coulomb and viscous from constant-velocity runs, the mass
from a step response."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rig.commission import identify
from rig.commission.motions import ConstantOpening, Hold
from rig.commission.session import Columns, CommissionError, Session, net_force
from rig.commission.steps.common import (
    Plot,
    StepResult,
    areas,
    calibrated_limits,
    check,
    measured_encoder_noise_counts,
    move_to,
    rounded,
    valve_model,
)
from rig.commission.steps.settings import Settings

Breakaway = tuple[float, float, float]     # (position, force to move positive, force to move negative)


@dataclass
class StepWindow:
    """The step response from breakaway until the mass fit's window ends: time, position, net force."""

    t_s: np.ndarray
    position_m: np.ndarray
    force_n: np.ndarray

    @property
    def samples(self) -> int:
        return int(self.t_s.size)


def step_friction(session: Session, settings: Settings) -> StepResult:
    config = session.config
    result = StepResult("friction")
    lo, hi = calibrated_limits(config)
    positions = _breakaway_positions(settings, lo, hi)
    session.confirm(f"friction: breakaway ramps at {len(positions)} positions between {positions[0]:+.3f} and "
                    f"{positions[-1]:+.3f} m, constant-velocity runs at {', '.join(f'{v:g}' for v in settings.speeds_mps)} "
                    f"m/s across [{lo:+.3f}, {hi:+.3f}] m and a step response")
    threshold = _motion_threshold(session, settings)
    breakaways, ramps = _breakaways(session, settings, positions, threshold)
    points = _constant_velocity_points(session, settings, lo, hi)
    if len(points) < settings.min_speed_runs:
        raise CommissionError("friction: too few constant-velocity stretches to fit Coulomb and viscous friction")
    window = _step_response(session, settings, lo, hi, threshold)
    fit, mass = _fit_friction_and_mass(points, window, config.plant.mass_kg)
    _report(result, breakaways, ramps, fit, mass, window)
    static_n = float(np.mean([0.5 * (p + m) for _, p, m in breakaways]))
    friction: dict[str, Any] = {"static_n": rounded(static_n, 2), "coulomb_n": rounded(max(0.0, fit.coulomb_n), 2),
                                "viscous_nspm": rounded(max(0.0, fit.viscous_nspm), 2)}
    if len(breakaways) > 1:
        friction["static_profile"] = [[rounded(x, 4), rounded(0.5 * (p + m), 2)] for x, p, m in breakaways]
    result.overlay = {"plant": {"mass_kg": rounded(mass.mass_kg, 3), "friction": friction}}
    result.measurements = {
        "breakaway": [{"position_m": x, "positive_n": p, "negative_n": m} for x, p, m in breakaways],
        "constant_velocity": [{"velocity_mps": v, "force_less_inertia_n": f} for v, f in fit.points],
        "coulomb_viscous_residual_rms_n": fit.residual_rms_n,
        "mass_residual_rms_m": mass.residual_rms_m,
        "motion_threshold_m": threshold,
    }
    return result


def _breakaway_positions(settings: Settings, lo: float, hi: float) -> list[float]:
    """Where the breakaway is measured: the centre, or n positions over the middle of the soft range."""
    n = settings.breakaway_positions
    span = settings.breakaway_span * (hi - lo) / 2
    centre = 0.5 * (lo + hi)
    return [centre] if n == 1 else list(np.linspace(centre - span, centre + span, n))


def _motion_threshold(session: Session, settings: Settings) -> float:
    """How far the piston must go to count as moved: above counts, noise and a share of the breakaway travel."""
    resolution = session.resolution_m
    return max(settings.motion_counts * resolution,
               settings.motion_noise * resolution * measured_encoder_noise_counts(session.config),
               settings.motion_travel * settings.breakaway_travel_m)


def _breakaways(session: Session, settings: Settings, positions: list[float],
                threshold: float) -> tuple[list[Breakaway], list[tuple[str, np.ndarray, np.ndarray, str]]]:
    """At each position, a slow opening both ways from rest: the net force at which the piston breaks away."""
    breakaways: list[Breakaway] = []
    series = []
    for i, target in enumerate(positions):
        move_to(session, "friction", settings, float(target), settings.move_speed_mps, f"to-{i}")
        forces = []
        for sign in (+1.0, -1.0):
            c, force = _breakaway_ramp(session, settings, f"{i}-{'pos' if sign > 0 else 'neg'}", sign, f"settle-{i}")
            found = identify.breakaway(c["t_s"], c["position_m"], force, session.resolution_m, threshold)
            if found is None:
                raise CommissionError(f"friction: no breakaway at {target:+.3f} m within {settings.breakaway_timeout_s:g} s "
                                      f"(net force reached {np.nanmax(np.abs(force)):.0f} N)")
            forces.append(abs(found.force_n))
            series.append((f"{target:+.2f} m {'+' if sign > 0 else '-'}", c["t_s"] - c["t_s"][0], force, "-"))
        breakaways.append((float(target), forces[0], forces[1]))
    return breakaways, series


def _breakaway_ramp(session: Session, settings: Settings, label: str, sign: float,
                    settle_label: str) -> tuple[Columns, np.ndarray]:
    config = session.config
    session.run_motion("friction", settle_label, Hold(session.layout, valve_model(config), settings.settle_s))
    opening = sign * settings.breakaway_opening * config.plant.valve.max_spool_m
    motion = ConstantOpening(session.layout, valve_model(config), opening, settings.breakaway_travel_m,
                             timeout_s=settings.breakaway_timeout_s, coast_s=settings.breakaway_coast_s)
    run = session.run_motion("friction", f"breakaway-{label}", motion)
    check(run, "friction")
    return run.columns, net_force(run.columns, *areas(config))


def _constant_velocity_points(session: Session, settings: Settings, lo: float, hi: float) -> list[identify.Stretch]:
    """Runs both ways at each speed over the middle of the soft range; their steady stretches."""
    margin = 0.5 * (1.0 - settings.speed_run_span) * (hi - lo)
    start, end = lo + margin, hi - margin
    points: list[identify.Stretch] = []
    move_to(session, "friction", settings, start, settings.move_speed_mps, "to-start")
    for speed in settings.speeds_mps:
        for target in (end, start):
            run = move_to(session, "friction", settings, target, speed, f"v{speed:g}-to-{target:+.2f}",
                          braking_mps2=settings.speed_run_braking_mps2)
            c = run.columns
            force = net_force(c, *areas(session.config))
            select = _steady_selection(c, speed, settings)
            stretch = identify.steady_stretch(c["velocity_mps"], c["acceleration_mps2"], force, select)
            if stretch is not None:
                points.append(stretch)
    return points


def _steady_selection(c: Columns, speed: float, settings: Settings) -> np.ndarray:
    """The ramp's middle: the reference moving at speed (not the braking), its first share left out (transient)."""
    moving = np.abs(c["theta2_mps"]) > settings.steady_speed * speed
    index = np.nonzero(moving)[0]
    select = np.zeros_like(moving)
    if index.size < settings.steady_min_samples:
        return select
    first, last = index[0], index[-1]
    begin = first + int(settings.steady_skip * (last - first))
    select[begin:last + 1] = moving[begin:last + 1]
    return select


def _step_response(session: Session, settings: Settings, lo: float, hi: float, threshold: float) -> StepWindow:
    """A larger opening from rest near the low end: the stretch from breakaway that the mass fit reads."""
    config = session.config
    move_to(session, "friction", settings, lo + settings.step_start * (hi - lo), settings.move_speed_mps, "to-step")
    session.run_motion("friction", "settle-step", Hold(session.layout, valve_model(config), settings.settle_s))
    step = ConstantOpening(session.layout, valve_model(config), settings.step_opening * config.plant.valve.max_spool_m,
                           settings.step_travel * (hi - lo), timeout_s=settings.step_timeout_s,
                           coast_s=settings.step_coast_s)
    run = session.run_motion("friction", "step-response", step)
    check(run, "friction")
    c = run.columns
    force = net_force(c, *areas(config))
    window = _moving_window(c, force, session.resolution_m, threshold, settings)
    if window is None:
        raise CommissionError("friction: the step response did not move the piston")
    i0, i1 = window
    closed = step.moved_at_s if step.moved_at_s is not None else math.inf
    t_end = min(c["t_s"][i0] + settings.mass_fit_s, closed)
    i1 = min(i1, int(np.searchsorted(c["t_s"], t_end)) + 1)
    return StepWindow(c["t_s"][i0:i1], c["position_m"][i0:i1], force[i0:i1])


def _moving_window(c: Columns, force: np.ndarray, resolution_m: float, threshold: float,
                   settings: Settings) -> tuple[int, int] | None:
    """From breakaway up to where the piston comes back to rest (or the record ends)."""
    found = identify.breakaway(c["t_s"], c["position_m"], force, resolution_m, threshold)
    if found is None:
        return None
    ok_index = np.nonzero(np.isfinite(c["position_m"]) & np.isfinite(force))[0]
    i0 = int(ok_index[found.index])
    end = c["t_s"].size
    moving = np.nonzero(np.abs(c["velocity_mps"][i0:]) > settings.rest_speed_mps)[0]
    if moving.size:
        end = min(end, i0 + int(moving[-1]) + 1)
    return (i0, end) if end - i0 >= settings.mass_fit_min_samples else None


def _fit_friction_and_mass(points: list[identify.Stretch], window: StepWindow,
                           configured_mass_kg: float) -> tuple[identify.FrictionFit, identify.MassFit]:
    """Coulomb and viscous with the configured mass, the mass with them, then the friction again with it.

    The runs' drift (M times their mean acceleration) wants the mass, the mass fit the friction: the
    mass fit hardly depends on it (inertia dominates its window), so once round is enough."""
    fit = identify.fit_coulomb_viscous(points, configured_mass_kg)
    mass = identify.fit_mass(window.t_s, window.position_m, window.force_n, fit.coulomb_n, fit.viscous_nspm,
                             configured_mass_kg)
    fit = identify.fit_coulomb_viscous(points, mass.mass_kg)
    mass = identify.fit_mass(window.t_s, window.position_m, window.force_n, fit.coulomb_n, fit.viscous_nspm,
                             mass.mass_kg)
    return fit, mass


def _report(result: StepResult, breakaways: list[Breakaway], ramps: list, fit: identify.FrictionFit,
            mass: identify.MassFit, window: StepWindow) -> None:
    static_values = [0.5 * (p + m) for _, p, m in breakaways]
    result.tables.append(("breakaway (static friction)", ["position [m]", "positive [N]", "negative [N]", "mean [N]"],
                          [[f"{x:+.3f}", f"{p:.1f}", f"{m:.1f}", f"{0.5 * (p + m):.1f}"] for x, p, m in breakaways]))
    result.plots.append(Plot("breakaway ramps: net pressure force", "t [s]", "F [N]", ramps))
    speeds = np.array([p[0] for p in fit.points])
    v_line = np.linspace(speeds.min(), speeds.max(), 50)
    result.plots.append(Plot("friction vs velocity", "v [m/s]", "F - M a [N]", [
        ("measured (run means)", speeds, np.array([p[1] for p in fit.points]), "o"),
        ("fit Fc sign(v) + Kf v", v_line, fit.coulomb_n * np.sign(v_line) + fit.viscous_nspm * v_line, "-"),
    ]))
    result.plots.append(Plot("step response and fitted model", "t [s]", "x [mm]", [
        ("measured", mass.t_s, mass.measured_m * 1e3, "-"),
        (f"model, M = {mass.mass_kg:.2f} kg", mass.t_s, mass.model_m * 1e3, "--")]))
    result.tables.append(("fits", ["quantity", "value", "residual"], [
        ["static friction (mean)", f"{float(np.mean(static_values)):.1f} N", f"spread {np.ptp(static_values):.1f} N"],
        ["Coulomb friction", f"{fit.coulomb_n:.1f} N", f"rms {fit.residual_rms_n:.2f} N over {len(fit.points)} runs"],
        ["viscous coefficient", f"{fit.viscous_nspm:.1f} N s/m", "same fit as Coulomb"],
        ["moving mass", f"{mass.mass_kg:.2f} kg",
         f"rms {mass.residual_rms_m * 1e3:.2f} mm over {window.samples} samples"],
    ]))
