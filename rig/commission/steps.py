"""The commissioning steps: bus, sensors, valve, stroke, friction, tune.

Each step runs its motions through the session (the ordinary loop and safety),
analyses the records with `identify`, and returns a StepResult: the overlay in
the config's own key names, the measurements behind it (`commissioning.<step>`),
and the tables and plots of the report. A step that cannot go on raises
CommissionError with one line saying why and what to change; the valve is
already safe by then (every motion ends with the loop's safe path).
"""

from __future__ import annotations

import datetime as dt
import importlib
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers.types import ValveLayout
from logs.record import LoopState
from rig import build
from rig.commission import identify
from rig.commission.motions import ConstantOpening, FillChamberA, Hold, Ramp, Staircase, ValveModel
from rig.commission.session import CommissionError, MotionRun, Session, net_force
from rig.config import RigConfig
from rig.rig_io import RigIOError

STEPS = ("bus", "sensors", "valve", "stroke", "friction", "tune")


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


@dataclass(frozen=True)
class Settings:
    """Procedure settings (commissioning.settings.* in the config overrides any of them)."""

    sensors_s: float = 0.5
    supply_tolerance: float = 0.15          # of (supply - exhaust): how far the supply may read off
    encoder_steady_counts: float = 20.0     # span allowed with the valve disabled
    approach_speed_mps: float = 0.08       # towards end stops (slow: the stop is met at this speed)
    move_speed_mps: float = 0.25           # positioning moves between tests, inside the soft limits
    move_kp: float = 0.1                    # moves: opening per velocity error, fraction of max_spool_m per m/s
    move_ki: float = 1.0                    # its integral, fraction of max_spool_m per (m/s) s
    move_opening_limit: float = 0.4         # fraction of max_spool_m
    stop_force: float = 0.4                 # an end stop holds against this fraction of Aa (supply - exhaust)
    valve_range: float = 0.25               # null search over +- this fraction of max_spool_m
    valve_step: float = 0.005               # staircase step, fraction of max_spool_m
    valve_dwell_s: float = 0.04
    valve_settle_s: float = 0.005
    direction_opening: float = 0.03         # fraction of max_spool_m beyond the dead band
    direction_travel_m: float = 0.005
    stroke_tolerance: float = 0.02          # an end stop must appear within stroke_m (1 + this)
    soft_limit_margin: float = 0.03         # of the usable stroke, at each end
    soft_limit_margin_min_m: float = 0.005
    breakaway_positions: int = 3
    breakaway_opening: float = 0.03         # fraction of max_spool_m beyond the dead band
    breakaway_travel_m: float = 0.5e-3
    speeds_mps: tuple[float, ...] = (0.2, 0.45, 0.8)
    speed_run_span: float = 0.8             # constant-velocity runs over this share of the soft range
    speed_run_braking_mps2: float = 1.5     # their braking before the end (the constant part is what counts)
    mass_fit_s: float = 0.3                 # the step response fitted from breakaway on (inertia dominates)
    step_opening: float = 0.12              # fraction of max_spool_m
    step_travel: float = 0.3                # fraction of the usable stroke
    poles: tuple[float, ...] = (10.0, 15.0, 20.0, 25.0, 30.0)
    compensations: tuple[Any, ...] = (False, "paper", "observer")   # controller.friction_compensation tried
    spool_headroom: float = 0.9             # proposed poles keep |command| below this of max_spool_m

    @classmethod
    def from_config(cls, config: RigConfig) -> Settings:
        given = dict(config.commissioning.get("settings", {}) or {})
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(given) - known)
        if unknown:
            raise CommissionError(f"commissioning.settings.{unknown[0]}: unknown setting "
                                  f"(known: {', '.join(sorted(known))})")
        if "speeds_mps" in given:
            given["speeds_mps"] = tuple(given["speeds_mps"])
        for name in ("poles", "compensations"):
            if name in given:
                given[name] = tuple(given[name])
        return cls(**given)


def run_step(name: str, session: Session) -> StepResult:
    settings = Settings.from_config(session.config)
    result = _STEPS[name](session, settings)
    result.measurements.setdefault("date", dt.datetime.now(dt.UTC).isoformat(timespec="seconds"))
    return result


# ------------------------------------------------------------------------- helpers


def _valve(config: RigConfig) -> ValveModel:
    v = config.plant.valve
    return ValveModel(v.null_offset_m, v.dead_band_m, v.max_spool_m)


def _areas(config: RigConfig) -> tuple[float, float]:
    c = build.cylinder_params(config.plant)
    return c.area_a_m2, c.area_b_m2


def _check(run: MotionRun, step: str) -> None:
    if run.trip is not None:
        raise CommissionError(f"{step}: stopped by safety, valve safe: {run.trip}")


def _wide_limits(config: RigConfig) -> tuple[float, float]:
    """Before the zero is known the soft limits are a stroke and a half either way of the encoder's zero."""
    reach = 1.5 * config.plant.stroke_m
    return (-reach, reach)


def _calibrated_limits(config: RigConfig) -> tuple[float, float]:
    lo, hi = config.safety.soft_limits_m
    return (lo, hi)


def _diagnose_direction(run: MotionRun, commanded_sign: float, config: RigConfig) -> str:
    """Which sign is wrong when the piston went the wrong way, from the physics of the run itself.

    Valve: the net pressure force must rise while the valve opens positive (beyond its null):
    the sum of opening times force rate is positive. Encoder: the pressure force does positive
    work on a moving piston (friction only takes energy), so the sum of force times measured
    velocity is positive unless the encoder counts the other way.
    """
    c = run.columns
    area_a, area_b = _areas(config)
    force = area_a * c["pressure_a_pa"] - area_b * c["pressure_b_pa"]
    opening = c["sent_a_m"] + config.plant.valve.null_offset_m
    v = c["velocity_mps"]
    ok = np.isfinite(force) & np.isfinite(opening) & np.isfinite(v)
    force, opening, v = force[ok], opening[ok], v[ok]
    if force.size < 10:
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


def _move_to_stop(session: Session, step: str, direction: float, settings: Settings,
                  max_travel_m: float, label: str) -> tuple[float, MotionRun]:
    config = session.config
    motion = _ramp(session, settings.approach_speed_mps, _ramp_time(max_travel_m, settings),
                   direction=direction, max_travel_m=max_travel_m)
    run = session.run_motion(step, label, motion, soft_limits_m=_wide_limits(config))
    _check(run, step)
    side = "negative" if direction < 0 else "positive"
    if motion.outcome == "reversed":
        raise CommissionError(f"{step}: commanded towards the {side} end, the piston went the other way: "
                              f"{_diagnose_direction(run, direction, config)}")
    if motion.outcome == "travel":
        raise CommissionError(
            f"{step}: no {side} end stop within {max_travel_m:.3f} m of travel (plant.stroke_m = "
            f"{config.plant.stroke_m:g} m): the cylinder is longer than configured, or the encoder scale is wrong; "
            "valve safe")
    if not motion.finished or math.isnan(motion.stall_position_m):
        raise CommissionError(f"{step}: the {side} end stop was not reached within {motion.duration_s:.0f} s")
    return motion.stall_position_m, run


def _ramp_time(distance_m: float, settings: Settings) -> float:
    return distance_m / settings.approach_speed_mps * 1.5 + 2.0


def _ramp(session: Session, speed_mps: float, duration_s: float, **kwargs) -> Ramp:
    config = session.config
    s = Settings.from_config(config)
    area_a, area_b = _areas(config)
    stop_force = s.stop_force * area_a * (config.plant.supply_pa - config.plant.exhaust_pa)
    max_spool = config.plant.valve.max_spool_m
    return Ramp(session.layout, _valve(config), speed_mps, duration_s, (area_a, area_b), stop_force,
                kp=s.move_kp * max_spool, ki=s.move_ki * max_spool, opening_limit_m=s.move_opening_limit * max_spool,
                **kwargs)


def _move_to(session: Session, step: str, target_m: float, speed_mps: float, label: str,
             limits: tuple[float, float] | None = None, braking_mps2: float = 0.3) -> MotionRun:
    config = session.config
    distance = abs(target_m) + config.plant.stroke_m
    motion = _ramp(session, speed_mps, distance / speed_mps + 3.0, target_m=target_m, accel_mps2=braking_mps2)
    run = session.run_motion(step, label, motion, soft_limits_m=limits)
    _check(run, step)
    if motion.outcome == "reversed":
        raise CommissionError(f"{step}: moving to {target_m:+.3f} m the piston went the other way: "
                              f"{_diagnose_direction(run, math.copysign(1.0, target_m), config)}")
    return run


# --------------------------------------------------------------------------- bus


def step_bus(session: Session, settings: Settings) -> StepResult:
    result = StepResult("bus")
    config = session.config
    nodes = config.can.nodes
    roles = ["encoder", "pressures", "valve_a"] + (["valve_b"] if session.layout.valve_count > 1 else [])
    if session.sim:
        result.tables.append(("devices", ["role", "node", "state"],
                              [[r, f"{getattr(nodes, r):#04x}", "in-process model (--sim)"] for r in roles]))
        result.measurements = {"devices": {r: {"node": getattr(nodes, r), "state": "simulated"} for r in roles}}
        return result
    session.say(f"bus: expecting {', '.join(f'{r} {getattr(nodes, r):#04x}' for r in roles)} on "
                f"{config.can.interface} {config.can.channel}")
    try:   # rig bus scan (#10: NMT state, CANopen identity over SDO); before it lands, the heartbeats
        bus_scan = importlib.import_module("rig.bus_scan")
    except ImportError:
        return _bus_by_heartbeats(session, result, roles)
    reports, others = bus_scan.scan(config)
    rows, devices = [], {}
    for r in reports:
        identity = getattr(r, "identity", None)
        ident = {k: getattr(identity, k) for k in ("device_type", "vendor_id", "product_code", "revision", "serial")
                 if identity is not None and getattr(identity, k, None) is not None}
        devices[r.role] = {"node": r.node_id, "driver": r.driver, "state": r.state or "silent", **ident}
        rows.append([r.role, f"{r.node_id:#04x}", r.driver, r.state or "-",
                     f"{ident['vendor_id']:#010x}/{ident['product_code']:#010x}" if "vendor_id" in ident else "-",
                     "ok" if r.problem is None else r.problem])
    result.tables.append(("bus scan", ["role", "node", "driver", "state", "vendor/product", "check"], rows))
    result.measurements = {"devices": devices, "unexpected_nodes": list(others)}
    problem = bus_scan.problems_line(reports)
    if problem:
        raise CommissionError(f"bus: {problem}")
    return result


def _bus_by_heartbeats(session: Session, result: StepResult, roles: list[str]) -> StepResult:
    """Without the bus scan: bring the devices up as rig run does and read their NMT states."""
    nodes = session.config.can.nodes
    io = build.can_rig(session.config)
    try:
        io.configure(0.0)     # NMT start and every device's heartbeat, or one line naming the silent ones
        states = {r: _state_name(io.heartbeats.status(r).state) for r in roles}
    except RigIOError as exc:
        io.make_safe()
        io.close()
        raise CommissionError(f"bus: {exc}") from None
    report = io.close()
    result.tables.append(("devices", ["role", "node", "state"],
                          [[r, f"{getattr(nodes, r):#04x}", states[r]] for r in roles]))
    result.tables.append(("bus", ["frames bad", "bus load"], [[report.frames_bad, _fmt(report.bus_load * 100, "%")]]))
    result.measurements = {"devices": {r: {"node": getattr(nodes, r), "state": states[r]} for r in roles},
                           "frames_bad": report.frames_bad}
    return result


def _state_name(state) -> str:
    from drivers.protocol import NmtState

    try:
        return NmtState(int(state)).name.lower()
    except (ValueError, TypeError):
        return str(state)


# --------------------------------------------------------------------------- sensors


def step_sensors(session: Session, settings: Settings) -> StepResult:
    config = session.config
    result = StepResult("sensors")
    motion = Hold(session.layout, _valve(config), settings.sensors_s)
    run = session.run_motion("sensors", "valve-disabled", motion, soft_limits_m=_wide_limits(config), arm_valve=False)
    result.logs.append(str(run.log_path))
    c = run.columns
    if run.trip is not None and "pressure" not in run.trip:
        _check(run, "sensors")
    pressures = {"a": c["pressure_a_pa"], "b": c["pressure_b_pa"], "supply": c["pressure_supply_pa"]}
    noise = identify.noise_levels(c["position_m"], pressures, session.resolution_m)
    still = identify.still_prefix(c["position_m"], session.resolution_m * settings.encoder_steady_counts)
    if still < c["position_m"].size and still >= 20:   # noise before a creeping piston moved
        steady = identify.noise_levels(c["position_m"][:still], {n: p[:still] for n, p in pressures.items()},
                                       session.resolution_m)
        noise = identify.Noise(steady.encoder_std_counts, noise.encoder_span_counts,
                               steady.pressure_std_pa, noise.pressure_mean_pa)
    elif still < 20:   # moving from the start (a pressure imbalance, no friction to hold it): the motion is no noise
        moving = identify.moving_noise_levels(c["position_m"], pressures, session.resolution_m)
        noise = identify.Noise(moving.encoder_std_counts, noise.encoder_span_counts,
                               moving.pressure_std_pa, noise.pressure_mean_pa)
    plant = config.plant
    supply = noise.pressure_mean_pa["supply"]
    rows = [["encoder", _fmt(noise.encoder_std_counts, "counts"), _fmt(noise.encoder_span_counts, "counts span"), ""]]
    for name in ("a", "b", "supply"):
        rows.append([f"pressure {name}", _fmt(noise.pressure_std_pa[name], "Pa"),
                     _fmt(noise.pressure_mean_pa[name] / 1e5, "bar"), ""])
    result.tables.append(("valve disabled: noise and levels", ["sensor", "std", "mean", ""], rows))
    result.plots.append(Plot("pressures, valve disabled", "t [s]", "p [bar]",
                             [(f"p{n}", c["t_s"], p / 1e5, "-") for n, p in pressures.items()]))
    result.measurements = {
        "encoder_noise_counts": noise.encoder_std_counts, "encoder_span_counts": noise.encoder_span_counts,
        "pressure_noise_pa": noise.pressure_std_pa, "pressure_mean_pa": noise.pressure_mean_pa,
        "log": str(run.log_path),
    }
    span = plant.supply_pa - plant.exhaust_pa
    if not math.isfinite(supply) or supply < plant.exhaust_pa + 0.5 * span:
        raise CommissionError(f"sensors: supply pressure absent: it reads {supply / 1e5:.2f} bar, plant.supply_pa is "
                              f"{plant.supply_pa / 1e5:g} bar; open the supply (valve safe)")
    if abs(supply - plant.supply_pa) > settings.supply_tolerance * span:
        raise CommissionError(f"sensors: supply reads {supply / 1e5:.2f} bar, plant.supply_pa is {plant.supply_pa / 1e5:g} bar: "
                              "set the regulator or plant.supply_pa")
    low, high = plant.exhaust_pa - 0.3e5, plant.supply_pa + 0.3e5
    for name in ("a", "b"):
        mean = noise.pressure_mean_pa[name]
        if not (low <= mean <= high):
            raise CommissionError(f"sensors: chamber {name.upper()} reads {mean / 1e5:.2f} bar, outside exhaust..supply "
                                  f"[{low / 1e5:.1f}, {high / 1e5:.1f}] bar: check that transmitter")
    if not math.isfinite(noise.encoder_span_counts):
        raise CommissionError("sensors: no encoder position with the valve disabled")
    if noise.encoder_span_counts > settings.encoder_steady_counts:
        # A disabled valve with a null error leaks: the piston creeps. Not a sensor fault; the valve step measures it.
        creep = noise.encoder_span_counts * session.resolution_m
        session.say(f"  note: the piston crept {creep * 1e3:.2f} mm in {settings.sensors_s:g} s with the valve disabled "
                    "(a leaking valve null, or unequal chamber forces and little friction); encoder noise taken before it moved "
                    "or from its smooth motion")
        result.measurements["creep_m"] = creep
    return result


# --------------------------------------------------------------------------- valve


def _noise_pa(config: RigConfig) -> float:
    measured = config.commissioning.get("sensors", {}).get("pressure_noise_pa", {})
    values = [v for k, v in measured.items() if k in ("a", "b") and isinstance(v, (int, float)) and math.isfinite(v)]
    return max(values) if values else 500.0


def step_valve(session: Session, settings: Settings) -> StepResult:
    config = session.config
    result = StepResult("valve")
    max_spool = config.plant.valve.max_spool_m
    session.confirm(f"valve: the piston moves at {settings.approach_speed_mps * 1e3:.0f} mm/s to the negative end stop "
                    f"(at most {config.plant.stroke_m:g} m), then small spool steps hold it there, then it moves "
                    f"{settings.direction_travel_m * 1e3:.0f} mm positive")
    # Start from an unknown valve: the search must not lean on an earlier guess.
    session.replace_config(_with_valve(config, 0.0, 0.0))
    stop, run = _move_to_stop(session, "valve", -1.0, settings, config.plant.stroke_m * (1 + settings.stroke_tolerance),
                              "approach")
    result.logs.append(str(run.log_path))
    dwell_samples = int(round((settings.valve_dwell_s - settings.valve_settle_s) / session.period_s))
    threshold = identify.rate_threshold(_noise_pa(config), dwell_samples, session.period_s)
    step = settings.valve_step * max_spool
    reach = settings.valve_range * max_spool
    up_levels = list(np.arange(-reach, reach + step / 2, step))
    # Two 3-port valves: valve B fills chamber B meanwhile, so the piston stays on the stop while valve A's
    # edges are found (B mirroring A's levels would move it off at B's own edges and bend chamber A's rate).
    pin_b = reach if session.layout is not ValveLayout.FIVE_PORT else None
    up = Staircase(session.layout, up_levels, settings.valve_dwell_s, settings.valve_settle_s, threshold, +1.0,
                   b_command_m=pin_b)
    run_up = session.run_motion("valve", "null-up", up, soft_limits_m=_wide_limits(config))
    _check(run_up, "valve")
    upper = identify.band_edge(up.rates, +1.0, threshold) if up.completed else None
    if upper is not None and upper <= up_levels[1]:
        raise CommissionError(f"valve: chamber A fills already at {upper * 1e3:+.3f} mm, the staircase's start: the valve "
                              "is reversed, or its null offset lies beyond commissioning.settings.valve_range")
    if upper is None:
        # Chamber A filling on the staircase's negative commands and emptying on its positive ones.
        if any(r < -threshold for _, r in up.rates[-5:]) or any(r > threshold for _, r in up.rates[:10]):
            raise CommissionError("valve: positive spool commands empty chamber A at the negative end stop: the valve is "
                                  "reversed; flip the valve's command sign (or swap its A and B ports)")
        raise CommissionError(f"valve: chamber A's pressure did not rise for commands up to {reach * 1e3:+.3f} mm: "
                              "no supply at the valve, or a null offset beyond commissioning.settings.valve_range")
    # Chamber A to mid pressure first: its exhaust flow (the lower edge) grows with its pressure.
    mid = 0.5 * (config.plant.supply_pa + config.plant.exhaust_pa)
    fill = FillChamberA(session.layout, upper + 0.05 * max_spool, mid, timeout_s=2.0, rest_command_m=upper - step,
                        b_command_m=pin_b)
    _check(session.run_motion("valve", "fill-a", fill, soft_limits_m=_wide_limits(config)), "valve")
    top = upper - step
    down_levels = list(np.arange(top, -reach - step / 2, -step))
    down = Staircase(session.layout, down_levels, settings.valve_dwell_s, settings.valve_settle_s, threshold, -1.0,
                     b_command_m=pin_b)
    run_down = session.run_motion("valve", "null-down", down, soft_limits_m=_wide_limits(config))
    _check(run_down, "valve")
    lower = identify.band_edge(down.rates, -1.0, threshold) if down.completed else None
    if lower is None:
        raise CommissionError(f"valve: chamber A did not exhaust for commands down to {-reach * 1e3:+.3f} mm")
    null_offset, band = identify.null_and_band(upper, lower)
    result.logs += [str(run_up.log_path), str(run_down.log_path)]
    # Direction: a small positive opening (beyond the band just found) must move the piston positive.
    session.replace_config(_with_valve(config, null_offset, band))
    valve = _valve(session.config)
    check = ConstantOpening(session.layout, valve, settings.direction_opening * max_spool, settings.direction_travel_m,
                            timeout_s=3.0)
    run_dir = session.run_motion("valve", "direction", check, soft_limits_m=_wide_limits(config))
    _check(run_dir, "valve")
    result.logs.append(str(run_dir.log_path))
    x = run_dir.columns["position_m"]
    moved = float(x[np.isfinite(x)][-1] - x[np.isfinite(x)][0]) if np.isfinite(x).sum() > 1 else 0.0
    if check.outcome == "timeout" or abs(moved) < settings.direction_travel_m / 2:
        force = net_force(run_dir.columns, *_areas(config))
        force = force[np.isfinite(force)]
        change = float(force[-1] - force[0]) if force.size > 1 else math.nan
        raise CommissionError(
            f"valve: a +{settings.direction_opening * max_spool * 1e3:.3f} mm opening changed the net pressure force by "
            f"{change:+.0f} N but the encoder moved {moved * 1e3:+.2f} mm: the encoder does not change (or the piston "
            "is blocked); valve safe")
    if moved < 0:
        raise CommissionError(f"valve: {_diagnose_direction(run_dir, +1.0, config)}")
    rows = [["upper edge (command)", _fmt(upper * 1e3, "mm")], ["lower edge (command)", _fmt(lower * 1e3, "mm")],
            ["null offset", _fmt(null_offset * 1e3, "mm") + f" ({null_offset / max_spool * 100:+.2f} % of range)"],
            ["dead band", _fmt(band * 1e3, "mm")], ["direction", f"positive command moved {moved * 1e3:+.1f} mm"]]
    result.tables.append(("null offset and dead band", ["quantity", "value"], rows))
    result.plots.append(Plot("null-offset search: chamber A pressure rate vs spool command", "command [mm]", "dpA/dt [bar/s]", [
        ("ascending", np.array([c for c, _ in up.rates]) * 1e3, np.array([r for _, r in up.rates]) / 1e5, "o-"),
        ("descending", np.array([c for c, _ in down.rates]) * 1e3, np.array([r for _, r in down.rates]) / 1e5, "s-"),
    ]))
    result.overlay = {"plant": {"valve": {"null_offset_m": _round(null_offset), "dead_band_m": _round(band)}}}
    result.measurements = {"upper_edge_m": upper, "lower_edge_m": lower, "rate_threshold_pas": threshold,
                           "negative_stop_m": stop, "direction_moved_m": moved,
                           "staircase": {"up": up.rates, "down": down.rates}}
    return result


def _with_valve(config: RigConfig, null_offset: float, band: float) -> RigConfig:
    valve = config.plant.valve.model_copy(update={"null_offset_m": null_offset, "dead_band_m": band})
    return config.model_copy(update={"plant": config.plant.model_copy(update={"valve": valve})})


def _round(value: float, digits: int = 9) -> float:
    return float(round(value, digits))


# --------------------------------------------------------------------------- stroke


def step_stroke(session: Session, settings: Settings) -> StepResult:
    config = session.config
    result = StepResult("stroke")
    stroke = config.plant.stroke_m
    travel = stroke * (1 + settings.stroke_tolerance)
    session.confirm(f"stroke: the piston moves at {settings.approach_speed_mps * 1e3:.0f} mm/s to the negative end "
                    f"stop, then to the positive one (at most {travel:.3f} m), then to the centre")
    negative, run_n = _move_to_stop(session, "stroke", -1.0, settings, travel, "to-negative-stop")
    positive, run_p = _move_to_stop(session, "stroke", +1.0, settings, travel, "to-positive-stop")
    usable = positive - negative
    if usable < 0.01 * stroke:
        raise CommissionError(f"stroke: the encoder moved {usable * 1e3:.2f} mm between the end stops: the encoder does "
                              "not change (or the piston is blocked)")
    centre = 0.5 * (positive + negative)
    run_c = _move_to(session, "stroke", centre, settings.move_speed_mps, "to-centre", limits=_wide_limits(config))
    resolution = session.resolution_m
    zero = config.calibration.encoder_zero_counts + int(round(centre / resolution))
    margin = max(settings.soft_limit_margin * usable, settings.soft_limit_margin_min_m)
    half = 0.5 * usable
    limits = [_round(-(half - margin), 6), _round(half - margin, 6)]
    result.logs += [str(r.log_path) for r in (run_n, run_p, run_c)]
    rows = [["negative stop (old zero)", _fmt(negative * 1e3, "mm")], ["positive stop (old zero)", _fmt(positive * 1e3, "mm")],
            ["usable stroke", _fmt(usable * 1e3, "mm") + f" (plant.stroke_m {stroke * 1e3:g} mm)"],
            ["encoder zero (centre)", f"{zero} counts"], ["proposed soft limits", f"[{limits[0]:+.4f}, {limits[1]:+.4f}] m"]]
    result.tables.append(("stroke", ["quantity", "value"], rows))
    for label, r in (("to negative stop", run_n), ("to positive stop", run_p), ("to centre", run_c)):
        result.plots.append(Plot(f"stroke: {label}", "t [s]", "x [mm] (old zero)",
                                 [("position", r.columns["t_s"], r.columns["position_m"] * 1e3, "-")]))
    result.overlay = {"calibration": {"encoder_zero_counts": zero}, "safety": {"soft_limits_m": limits},
                      "plant": {"stroke_m": _round(usable, 4) if abs(usable - stroke) > 0.01 * stroke else stroke}}
    result.measurements = {"negative_stop_m": negative, "positive_stop_m": positive, "usable_stroke_m": usable,
                           "centre_old_zero_m": centre, "margin_m": margin}
    return result


# --------------------------------------------------------------------------- friction


def step_friction(session: Session, settings: Settings) -> StepResult:
    config = session.config
    result = StepResult("friction")
    lo, hi = _calibrated_limits(config)
    max_spool = config.plant.valve.max_spool_m
    area_a, area_b = _areas(config)
    n = settings.breakaway_positions
    span = 0.6 * (hi - lo) / 2
    centre = 0.5 * (lo + hi)
    positions = [centre] if n == 1 else list(np.linspace(centre - span, centre + span, n))
    session.confirm(f"friction: breakaway ramps at {n} positions between {positions[0]:+.3f} and {positions[-1]:+.3f} m, "
                    f"constant-velocity runs at {', '.join(f'{v:g}' for v in settings.speeds_mps)} m/s across "
                    f"[{lo:+.3f}, {hi:+.3f}] m and a step response")
    threshold = max(5 * session.resolution_m, 3 * session.resolution_m * _encoder_noise(config), settings.breakaway_travel_m / 4)
    breakaways: list[tuple[float, float, float]] = []     # (position, +force, -force)
    plot_series = []
    for i, target in enumerate(positions):
        _move_to(session, "friction", float(target), settings.move_speed_mps, f"to-{i}")
        forces = []
        for sign in (+1.0, -1.0):
            session.run_motion("friction", f"settle-{i}", Hold(session.layout, _valve(session.config), 0.3))
            ramp = ConstantOpening(session.layout, _valve(session.config), sign * settings.breakaway_opening * max_spool,
                                   settings.breakaway_travel_m, timeout_s=6.0, coast_s=0.3)
            run = session.run_motion("friction", f"breakaway-{i}-{'pos' if sign > 0 else 'neg'}", ramp)
            _check(run, "friction")
            c = run.columns
            force = net_force(c, area_a, area_b)
            found = identify.breakaway(c["t_s"], c["position_m"], force, session.resolution_m, threshold)
            if found is None:
                raise CommissionError(f"friction: no breakaway at {target:+.3f} m within 6 s "
                                      f"(net force reached {np.nanmax(np.abs(force)):.0f} N)")
            forces.append(abs(found.force_n))
            plot_series.append((f"{target:+.2f} m {'+' if sign > 0 else '-'}", c["t_s"] - c["t_s"][0], force, "-"))
        breakaways.append((float(target), forces[0], forces[1]))
    static_values = [0.5 * (p + m) for _, p, m in breakaways]
    static_n = float(np.mean(static_values))
    profile = [[_round(x, 4), _round(0.5 * (p + m), 2)] for x, p, m in breakaways]
    result.tables.append(("breakaway (static friction)", ["position [m]", "positive [N]", "negative [N]", "mean [N]"],
                          [[f"{x:+.3f}", f"{p:.1f}", f"{m:.1f}", f"{0.5 * (p + m):.1f}"] for x, p, m in breakaways]))
    result.plots.append(Plot("breakaway ramps: net pressure force", "t [s]", "F [N]", plot_series))

    # Constant-velocity runs, both ways, over the middle of the stroke.
    margin = 0.5 * (1.0 - settings.speed_run_span) * (hi - lo)
    start, end = lo + margin, hi - margin
    points: list[identify.Stretch] = []
    _move_to(session, "friction", start, settings.move_speed_mps, "to-start")
    for speed in settings.speeds_mps:
        for target in (end, start):
            run = _move_to(session, "friction", target, speed, f"v{speed:g}-to-{target:+.2f}",
                           braking_mps2=settings.speed_run_braking_mps2)
            c = run.columns
            force = net_force(c, area_a, area_b)
            select = _steady_selection(c, speed, target)
            stretch = identify.steady_stretch(c["velocity_mps"], c["acceleration_mps2"], force, select)
            if stretch is not None:
                points.append(stretch)
    if len(points) < 3:
        raise CommissionError("friction: too few constant-velocity stretches to fit Coulomb and viscous friction")
    fit = identify.fit_coulomb_viscous(points, config.plant.mass_kg)
    # Step response: a larger opening from rest, the measured force driving the fitted mass.
    step_start = lo + 0.15 * (hi - lo)
    _move_to(session, "friction", step_start, settings.move_speed_mps, "to-step")
    session.run_motion("friction", "settle-step", Hold(session.layout, _valve(session.config), 0.3))
    step = ConstantOpening(session.layout, _valve(session.config), settings.step_opening * max_spool,
                           settings.step_travel * (hi - lo), timeout_s=2.0, coast_s=0.5)
    run = session.run_motion("friction", "step-response", step)
    _check(run, "friction")
    c = run.columns
    force = net_force(c, area_a, area_b)
    window = _step_window(c, force, session.resolution_m, threshold)
    if window is None:
        raise CommissionError("friction: the step response did not move the piston")
    i0, i1 = window
    closed = step.moved_at_s if step.moved_at_s is not None else math.inf
    t_end = min(c["t_s"][i0] + settings.mass_fit_s, closed)
    i1 = min(i1, int(np.searchsorted(c["t_s"], t_end)) + 1)
    mass = identify.fit_mass(c["t_s"][i0:i1], c["position_m"][i0:i1], force[i0:i1], fit.coulomb_n,
                             fit.viscous_nspm, config.plant.mass_kg)
    # The runs' drift (M times their mean acceleration) wants the mass, the mass fit the friction:
    # the mass fit hardly depends on it (inertia dominates its window), so once round is enough.
    fit = identify.fit_coulomb_viscous(points, mass.mass_kg)
    mass = identify.fit_mass(c["t_s"][i0:i1], c["position_m"][i0:i1], force[i0:i1], fit.coulomb_n,
                             fit.viscous_nspm, mass.mass_kg)
    v_line = np.linspace(min(p[0] for p in fit.points), max(p[0] for p in fit.points), 50)
    result.plots.append(Plot("friction vs velocity", "v [m/s]", "F - M a [N]", [
        ("measured (run means)", np.array([p[0] for p in fit.points]), np.array([p[1] for p in fit.points]), "o"),
        ("fit Fc sign(v) + Kf v", v_line, fit.coulomb_n * np.sign(v_line) + fit.viscous_nspm * v_line, "-"),
    ]))
    result.plots.append(Plot("step response and fitted model", "t [s]", "x [mm]", [
        ("measured", mass.t_s, mass.measured_m * 1e3, "-"), (f"model, M = {mass.mass_kg:.2f} kg", mass.t_s, mass.model_m * 1e3, "--")]))
    result.tables.append(("fits", ["quantity", "value", "residual"], [
        ["static friction (mean)", f"{static_n:.1f} N", f"spread {np.ptp(static_values):.1f} N"],
        ["Coulomb friction", f"{fit.coulomb_n:.1f} N", f"rms {fit.residual_rms_n:.2f} N over {len(points)} runs"],
        ["viscous coefficient", f"{fit.viscous_nspm:.1f} N s/m", ""],
        ["moving mass", f"{mass.mass_kg:.2f} kg", f"rms {mass.residual_rms_m * 1e3:.2f} mm over {i1 - i0} samples"],
    ]))
    friction: dict[str, Any] = {"static_n": _round(static_n, 2), "coulomb_n": _round(max(0.0, fit.coulomb_n), 2),
                                "viscous_nspm": _round(max(0.0, fit.viscous_nspm), 2)}
    if len(profile) > 1:
        friction["static_profile"] = profile
    result.overlay = {"plant": {"mass_kg": _round(mass.mass_kg, 3), "friction": friction}}
    result.measurements = {
        "breakaway": [{"position_m": x, "positive_n": p, "negative_n": m} for x, p, m in breakaways],
        "constant_velocity": [{"velocity_mps": v, "force_less_inertia_n": f} for v, f in fit.points],
        "coulomb_viscous_residual_rms_n": fit.residual_rms_n,
        "mass_residual_rms_m": mass.residual_rms_m,
        "motion_threshold_m": threshold,
    }
    return result


def _encoder_noise(config: RigConfig) -> float:
    value = config.commissioning.get("sensors", {}).get("encoder_noise_counts", 0.0)
    return value if isinstance(value, (int, float)) and math.isfinite(value) else 0.0


def _steady_selection(c: dict[str, np.ndarray], speed: float, target: float) -> np.ndarray:
    """The ramp's middle: the reference moving at speed, the first 40 % of the ramp left out (transient)."""
    moving = np.abs(c["theta2_mps"]) > 0.98 * speed     # not the braking before the target
    index = np.nonzero(moving)[0]
    select = np.zeros_like(moving)
    if index.size < 20:
        return select
    first, last = index[0], index[-1]
    begin = first + int(0.4 * (last - first))
    select[begin:last + 1] = moving[begin:last + 1]
    return select


def _step_window(c: dict[str, np.ndarray], force: np.ndarray, resolution_m: float, threshold: float) -> tuple[int, int] | None:
    found = identify.breakaway(c["t_s"], c["position_m"], force, resolution_m, threshold)
    if found is None:
        return None
    ok_index = np.nonzero(np.isfinite(c["position_m"]) & np.isfinite(force))[0]
    i0 = int(ok_index[found.index])
    v = c["velocity_mps"]
    # Up to where the piston comes back to rest (or the record ends).
    end = c["t_s"].size
    moving = np.nonzero(np.abs(v[i0:]) > 0.01)[0]
    if moving.size:
        last_moving = i0 + int(moving[-1])
        end = min(end, last_moving + 1)
    return (i0, end) if end - i0 >= 20 else None


# --------------------------------------------------------------------------- tune


def verification_trajectory(config: RigConfig) -> dict[str, Any]:
    """The paper's cosine (end to end in 2 s of a 4 s period) scaled to the calibrated soft limits."""
    lo, hi = config.safety.soft_limits_m
    half = 0.5 * (hi - lo)
    return {"kind": "cosine", "amplitude_m": _round(0.9 * half, 4), "offset_m": _round(0.5 * (lo + hi), 4),
            "period_s": 4.0, "duration_s": 2.0, "hold_s": 0.0}


def step_tune(session: Session, settings: Settings) -> StepResult:
    from rig.simulate import simulate

    config = session.config
    result = StepResult("tune")
    trajectory = verification_trajectory(config)
    max_spool = config.plant.valve.max_spool_m
    noise = _noise_pa(config) if config.commissioning.get("sensors") else config.emulator.sensors.pressure_noise_pa
    candidates = []
    for pole in settings.poles:
        for compensation in settings.compensations:
            trial = _trial_config(config, trajectory, pole, compensation, noise)
            outcome = simulate(trial)
            s = outcome.summary
            # The paper's compensation opens the valve fully at breakaway by design: judge the rest.
            commands = [abs(r.command_a_m) for r in outcome.result.records
                        if not r.breakaway and r.state == int(LoopState.RUN)]
            candidates.append({"pole": pole, "friction_compensation": compensation, "trip": outcome.trip,
                               "max_error_m": _number(s.get("max_abs_error_m")), "rms_error_m": _number(s.get("rms_error_m")),
                               "peak_command_m": float(np.nanmax(commands)) if commands else math.nan})
    fit = [c for c in candidates if c["trip"] is None and c["peak_command_m"] <= settings.spool_headroom * max_spool
           and math.isfinite(c["max_error_m"])]
    if not fit:
        fit = [c for c in candidates if c["trip"] is None and math.isfinite(c["max_error_m"])]
    if not fit:
        raise CommissionError("tune: no candidate pole tracks the scaled trajectory in simulation without a trip")
    best = min(fit, key=lambda c: c["rms_error_m"])
    pole = best["pole"]
    bandwidth = float(min(max(8.0 * pole, 60.0), 0.4 / config.loop.period_s))
    result.tables.append(("candidates (identified plant, simulated)", ["pole [rad/s]", "friction comp.", "max |e| [mm]",
                                                                         "rms e [mm]", "peak |u| [% of max]", "trip"],
                          [[f"-{c['pole']:g} (x3)", c["friction_compensation"] or "off",
                            f"{c['max_error_m'] * 1e3:.2f}", f"{c['rms_error_m'] * 1e3:.2f}",
                            f"{c['peak_command_m'] / max_spool * 100:.0f}", c["trip"] or ""] for c in candidates]))
    overlay = {"controller": {"poles": [-pole] * 3, "friction_compensation": best["friction_compensation"]},
               "estimator": {"bandwidth_rad_s": _round(bandwidth, 1)}}
    # Verification on the rig: approach the start, then the chosen controller on the scaled trajectory.
    start = trajectory["offset_m"] - trajectory["amplitude_m"]
    session.confirm(f"tune: the piston moves to {start:+.3f} m, then follows the paper's cosine "
                    f"{start:+.3f} -> {trajectory['offset_m'] + trajectory['amplitude_m']:+.3f} m in 2 s "
                    f"with {config.controller.name}, poles -{pole:g}")
    # The verification run approaches its start itself, as rig run does (trajectory.approach).
    verify_config = _merge_config(config, {**overlay, "trajectory": trajectory})
    run = session.run_controller("tune", "verification", verify_config)
    c = run.columns
    running = np.isfinite(c["theta1_m"])
    error = (c["position_m"] - c["theta1_m"])[running]
    max_error = float(np.nanmax(np.abs(error))) if error.size else math.nan
    rms_error = float(np.sqrt(np.nanmean(error**2))) if error.size else math.nan
    result.tables.append(("verification on the rig", ["controller", "poles", "max |e| [mm]", "rms e [mm]", "trip"],
                          [[config.controller.name, f"-{pole:g} (x3)", f"{max_error * 1e3:.2f}", f"{rms_error * 1e3:.2f}",
                            run.trip or ""]]))
    result.plots.append(Plot("verification: scaled paper trajectory", "t [s]", "x [mm]", [
        ("reference", c["t_s"], c["theta1_m"] * 1e3, "--"), ("measured", c["t_s"], c["position_m"] * 1e3, "-")]))
    result.logs.append(str(run.log_path))
    result.overlay = overlay
    result.measurements = {"candidates": candidates, "chosen_pole_rad_s": pole, "trajectory": trajectory,
                           "verification": {"max_error_m": max_error, "rms_error_m": rms_error, "trip": run.trip}}
    if run.trip is not None:
        raise CommissionError(f"tune: the verification run tripped, valve safe: {run.trip}")
    return result


def _trial_config(config: RigConfig, trajectory: dict[str, Any], pole: float, compensation: bool,
                  noise_pa: float) -> RigConfig:
    overlay = {
        "controller": {"poles": [-pole] * 3, "friction_compensation": compensation},
        "estimator": {"bandwidth_rad_s": float(min(max(8.0 * pole, 60.0), 0.4 / config.loop.period_s))},
        "trajectory": trajectory,
        # From the stroke's centre, as the verification run will: rig run's approach is part of the trial.
        "plant": {"initial": {"position_m": trajectory["offset_m"], "velocity_mps": 0.0}},
        "simulate": {"sensors": "modelled"},
        "calibration": {"encoder_zero_counts": 0},
        "logging": {"enabled": False},
    }
    merged = _merge_config(config, overlay)
    # The identified plant is the truth of this simulation: no emulator.plant, the measured noise.
    emulator = merged.emulator.model_copy(update={
        "plant": {}, "faults": type(merged.emulator.faults)(),
        "sensors": merged.emulator.sensors.model_copy(update={"encoder_zero_counts": 0, "pressure_noise_pa": noise_pa})})
    return merged.model_copy(update={"emulator": emulator})


def _merge_config(config: RigConfig, overlay: dict[str, Any]) -> RigConfig:
    from rig.config import _deep_merge, _validate

    return _validate(RigConfig, _deep_merge(config.model_dump(), overlay))


def _number(value: Any) -> float:
    """A summary figure as a float (nan when the run never got that far)."""
    return float(value) if isinstance(value, (int, float)) else math.nan


def _fmt(value: float, unit: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value:.4g} {unit}"


_STEPS = {"bus": step_bus, "sensors": step_sensors, "valve": step_valve, "stroke": step_stroke,
          "friction": step_friction, "tune": step_tune}
