"""sensors: noise and levels with the valve disabled; the supply there, both chambers within exhaust..supply."""

from __future__ import annotations

import math

from rig.commission import identify
from rig.commission.motions import Hold
from rig.commission.session import Columns, CommissionError, Session
from rig.commission.steps.common import Plot, StepResult, check, fmt, valve_model, wide_limits
from rig.commission.steps.settings import Settings


def step_sensors(session: Session, settings: Settings) -> StepResult:
    config = session.config
    result = StepResult("sensors")
    motion = Hold(session.layout, valve_model(config), settings.sensors_s)
    run = session.run_motion("sensors", "valve-disabled", motion, soft_limits_m=wide_limits(config), arm_valve=False)
    result.logs.append(str(run.log_path))
    c = run.columns
    if run.trip is not None and "pressure" not in run.trip:
        check(run, "sensors")
    pressures = {"a": c["pressure_a_pa"], "b": c["pressure_b_pa"], "supply": c["pressure_supply_pa"]}
    noise = _noise(session, settings, c, pressures)
    rows = [["encoder", fmt(noise.encoder_std_counts, "counts"), fmt(noise.encoder_span_counts, "counts span")]]
    for name in ("a", "b", "supply"):
        rows.append([f"pressure {name}", fmt(noise.pressure_std_pa[name], "Pa"),
                     fmt(noise.pressure_mean_pa[name] / 1e5, "bar")])
    result.tables.append(("valve disabled: noise and levels", ["sensor", "std", "mean"], rows))
    result.plots.append(Plot("pressures, valve disabled", "t [s]", "p [bar]",
                             [(f"p{n}", c["t_s"], p / 1e5, "-") for n, p in pressures.items()]))
    result.measurements = {
        "encoder_noise_counts": noise.encoder_std_counts, "encoder_span_counts": noise.encoder_span_counts,
        "pressure_noise_pa": noise.pressure_std_pa, "pressure_mean_pa": noise.pressure_mean_pa,
        "log": str(run.log_path),
    }
    _check_levels(session, settings, noise)
    if noise.encoder_span_counts > settings.encoder_steady_counts:
        # A disabled valve with a null error leaks: the piston creeps. Not a sensor fault; the valve step measures it.
        creep = noise.encoder_span_counts * session.resolution_m
        session.say(f"  note: the piston crept {creep * 1e3:.2f} mm in {settings.sensors_s:g} s with the valve disabled "
                    "(a leaking valve null, or unequal chamber forces and little friction); encoder noise taken before it moved "
                    "or from its smooth motion")
        result.measurements["creep_m"] = creep
    return result


def _noise(session: Session, settings: Settings, c: Columns, pressures: Columns) -> identify.Noise:
    """Noise of a piston at rest: before a creeping piston moved, or around a moving one's smooth motion."""
    resolution = session.resolution_m
    noise = identify.noise_levels(c["position_m"], pressures, resolution)
    still = identify.still_prefix(c["position_m"], resolution * settings.encoder_steady_counts)
    if settings.noise_min_samples <= still < c["position_m"].size:   # noise before a creeping piston moved
        steady = identify.noise_levels(c["position_m"][:still], {n: p[:still] for n, p in pressures.items()},
                                       resolution)
        return identify.Noise(steady.encoder_std_counts, noise.encoder_span_counts,
                              steady.pressure_std_pa, noise.pressure_mean_pa)
    if still < settings.noise_min_samples:   # moving from the start (a pressure imbalance, no friction to hold it)
        moving = identify.moving_noise_levels(c["position_m"], pressures, resolution)
        return identify.Noise(moving.encoder_std_counts, noise.encoder_span_counts,
                              moving.pressure_std_pa, noise.pressure_mean_pa)
    return noise


def _check_levels(session: Session, settings: Settings, noise: identify.Noise) -> None:
    """The supply there and near plant.supply_pa, the chambers between exhaust and supply, an encoder reading."""
    plant = session.config.plant
    supply = noise.pressure_mean_pa["supply"]
    span = plant.supply_pa - plant.exhaust_pa
    if not math.isfinite(supply) or supply < plant.exhaust_pa + settings.supply_present * span:
        raise CommissionError(f"sensors: supply pressure absent: it reads {supply / 1e5:.2f} bar, plant.supply_pa is "
                              f"{plant.supply_pa / 1e5:g} bar; open the supply (valve safe)")
    if abs(supply - plant.supply_pa) > settings.supply_tolerance * span:
        raise CommissionError(f"sensors: supply reads {supply / 1e5:.2f} bar, plant.supply_pa is {plant.supply_pa / 1e5:g} bar: "
                              "set the regulator or plant.supply_pa")
    low, high = plant.exhaust_pa - settings.chamber_margin_pa, plant.supply_pa + settings.chamber_margin_pa
    for name in ("a", "b"):
        mean = noise.pressure_mean_pa[name]
        if not (low <= mean <= high):
            raise CommissionError(f"sensors: chamber {name.upper()} reads {mean / 1e5:.2f} bar, outside exhaust..supply "
                                  f"[{low / 1e5:.1f}, {high / 1e5:.1f}] bar: check that transmitter")
    if not math.isfinite(noise.encoder_span_counts):
        raise CommissionError("sensors: no encoder position with the valve disabled")
