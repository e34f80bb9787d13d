"""Configuration: YAML in, typed and validated objects out.

Every key has its unit in its name (``mass_kg``, ``supply_pa``); values are
plain numbers in SI units. Unknown keys, wrong types and impossible values stop
with one line naming the key and why (`ConfigError`), before any bus is touched.
"""

from __future__ import annotations

import copy
import difflib
import re
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator


class ConfigError(ValueError):
    """A config the user wrote is wrong; the message is one line naming the key."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# --------------------------------------------------------------------------- plant


class InitialState(_Section):
    position_m: float = -0.5
    velocity_mps: float = 0.0
    pressure_a_pa: float = Field(4.5e5, gt=0)
    pressure_b_pa: float = Field(4.2e5, gt=0)


ForceProfile = list[tuple[float, float]]


class Friction(_Section):
    static_n: float = Field(0.0, ge=0)
    coulomb_n: float = Field(0.0, ge=0)
    viscous_nspm: float = Field(15.0, ge=0)
    # Optional (position_m, force_n) points; they replace the scalar along the stroke.
    static_profile: ForceProfile | None = None
    coulomb_profile: ForceProfile | None = None

    @model_validator(mode="after")
    def _profiles_sorted(self) -> Friction:
        for name in ("static_profile", "coulomb_profile"):
            profile = getattr(self, name)
            if profile is None:
                continue
            xs = [x for x, _ in profile]
            if len(xs) < 1 or xs != sorted(xs) or len(set(xs)) != len(xs):
                raise ValueError(f"{name}: positions must be strictly increasing")
            if any(force < 0 for _, force in profile):
                raise ValueError(f"{name}: forces must be >= 0")
        return self


class Valve(_Section):
    layout: Literal["five_port", "two_three_port"] = "five_port"
    max_spool_m: float = Field(1.0e-3, gt=0)
    port_width_m: float = Field(8.0e-3, gt=0)
    port_width_b_m: float | None = Field(None, gt=0)   # two-valve rigs: valve B if it differs
    time_constant_s: float = Field(0.0, ge=0)
    null_offset_m: float = 0.0
    dead_band_m: float = Field(0.0, ge=0)


class Plant(_Section):
    mass_kg: float = Field(10.0, gt=0)
    bore_m: float = Field(0.032, gt=0)
    rod_m: float = Field(0.0, ge=0)            # 0: rodless (A_a = A_b)
    stroke_m: float = Field(1.0, gt=0)
    dead_length_m: float = Field(0.10, gt=0)
    supply_pa: float = Field(6.0e5, gt=0)
    exhaust_pa: float = Field(1.0e5, gt=0)
    temperature_k: float = Field(293.0, gt=0)
    discharge_coefficient: float = Field(0.8, gt=0, le=1)
    heat_ratio: float = Field(1.4, gt=1)
    gas_constant_jpkgk: float = Field(287.0, gt=0)
    friction: Friction = Friction()
    valve: Valve = Valve()
    initial: InitialState = InitialState()

    @model_validator(mode="after")
    def _physical(self) -> Plant:
        if self.supply_pa <= self.exhaust_pa:
            raise ValueError("supply_pa: must exceed exhaust_pa")
        if self.rod_m >= self.bore_m:
            raise ValueError("rod_m: must be smaller than bore_m")
        if abs(self.initial.position_m) > self.stroke_m / 2:
            raise ValueError(f"initial.position_m: must lie within +-stroke_m/2 = +-{self.stroke_m / 2:g} m")
        return self


# ------------------------------------------------------------------ emulator


class Sensors(_Section):
    encoder_resolution_m: float = Field(1.0e-6, gt=0)
    encoder_zero_counts: int = 0
    pressure_offset_pa: float = 0.0
    pressure_noise_pa: float = Field(0.0, ge=0)
    seed: int = 0


class Faults(_Section):
    """Fault injection for the emulator (times from the emulator's start; null = never)."""

    drop_rate: float = Field(0.0, ge=0, le=1)
    latency_s: float = Field(0.0, ge=0)
    stuck_encoder_after_s: float | None = Field(None, ge=0)
    noisy_pressure_pa: float = Field(0.0, ge=0)
    stuck_valve_after_s: float | None = Field(None, ge=0)
    heartbeat_silence_after_s: float | None = Field(None, ge=0)
    seed: int = 0                                  # the drop and extra-noise draws (reproducible runs)


class Emulator(_Section):
    # Partial plant section: the "true" plant differs from the controller's model here.
    plant: dict[str, Any] = Field(default_factory=dict)
    sensors: Sensors = Sensors()
    faults: Faults = Faults()
    substep_s: float = Field(2.5e-4, gt=0)
    heartbeat_timeout_s: float = Field(0.3, gt=0)   # the valve's consumer timeout for the rig's heartbeat
    # CANopen devices boot into pre-operational and wait for NMT start; true = self-starting devices.
    start_operational: bool = False
    idle_step_s: float = Field(1.0e-3, gt=0)        # real time: advance the model at least this often
    # Test hooks for `rig bus scan`: roles the emulator does not impersonate, and 0x1000 values it reports instead.
    absent: list[Literal["encoder", "pressures", "valve_a", "valve_b"]] = Field(default_factory=list)
    device_types: dict[Literal["encoder", "pressures", "valve_a", "valve_b"], int] = Field(default_factory=dict)


# ---------------------------------------------------------------- controller


class Pid(_Section):
    """PID/PVA baseline gains in spool metres per unit (defaults tuned on the paper's cosine)."""

    kp: float = Field(0.006, ge=0)         # m of spool per m of error
    ki: float = Field(0.005, ge=0)
    kd: float = Field(1.0e-3, ge=0)
    kv: float = Field(4.5e-4, ge=0)        # velocity feed-forward
    ka: float = Field(0.0, ge=0)           # acceleration feed-forward
    integral_limit_m: float = Field(3.0e-4, ge=0)


class Estimator(_Section):
    """Velocity and acceleration from encoder position (used whenever sensors are real or modelled)."""

    kind: Literal["observer", "polyfit"] = "observer"
    bandwidth_rad_s: float = Field(150.0, gt=0)
    window: int = Field(31, ge=4)


class Observer(_Section):
    """controller.friction_compensation=observer: force observer + holding (null = derived from the plant)."""

    model: Literal["coulomb", "lumped"] = "coulomb"    # lumped: d^ a random walk only (the comparison)
    bandwidth_rad_s: float | None = Field(None, gt=0)   # null: 8x the fastest pole, at most 0.35 / loop.period_s
    hold: bool = True                                    # at rest on target: keep still instead of hunting
    hold_window_m: float = Field(5.0e-5, gt=0)          # the target window of a positioner (+-)


class Controller(_Section):
    name: str = "eq16"
    friction_compensation: Literal[False, "paper", "observer"] = False   # true = paper (Section 6)
    observer: Observer = Observer()
    poles: list[float] = Field(default_factory=lambda: [-15.0, -15.0, -15.0], min_length=3, max_length=3)
    kappa: float = Field(100.0, ge=0)
    x1max_m: float = Field(0.5, gt=0)
    mu: float = Field(0.75, gt=0, lt=1.5)
    eta: float = Field(0.70, gt=0, lt=1.5)
    q: float = Field(10.0, gt=0)
    pb_set_pa: float = Field(3.5e5, ge=0)      # two-valve laws: chamber B pressure to hold (0 = the paper's V2 = 0)
    pid: Pid = Pid()

    @field_validator("friction_compensation", mode="before")
    @classmethod
    def _true_is_paper(cls, value: Any) -> Any:
        return "paper" if value is True else value

    @model_validator(mode="after")
    def _stable(self) -> Controller:
        if any(p >= 0 for p in self.poles):
            raise ValueError("poles: must all be negative (rad/s) for a stable error dynamics")
        return self


class Trajectory(_Section):
    kind: Literal["cosine", "point_to_point", "sine", "segments"] = "cosine"
    duration_s: float = Field(2.0, gt=0)
    amplitude_m: float = Field(0.5, ge=0)
    period_s: float = Field(4.0, gt=0)
    offset_m: float = 0.0
    start_m: float = 0.0
    end_m: float = 0.0
    segments: list[dict[str, Any]] = Field(default_factory=list)
    hold_s: float = Field(0.0, ge=0)       # run on after the trajectory ends, holding its end


# -------------------------------------------------------------- loop, safety, bus


class Realtime(_Section):
    sched_fifo: bool = False
    priority: int = Field(50, ge=1, le=99)
    cpu: int | None = Field(None, ge=0)
    lock_memory: bool = False
    gc: Literal["enabled", "frozen", "disabled"] = "frozen"
    spin_s: float = Field(2.0e-4, ge=0)    # sleep to this long before the deadline, then spin


class Loop(_Section):
    period_s: float = Field(1.0e-3, gt=0)
    sensor_wait_s: float = Field(7.0e-4, ge=0)   # wait at most this long for a cycle's sensor frames
    overrun_trip_after: int = Field(0, ge=0)     # consecutive overruns that trip; 0 = count only
    arm_fresh_cycles: int = Field(1, ge=1)       # cycles with every sensor fresh before the valve is commanded
    lockstep: bool = False
    realtime: Realtime = Realtime()

    @model_validator(mode="after")
    def _fits_the_period(self) -> Loop:
        period_us = self.period_s * 1e6
        if self.sensor_wait_s >= self.period_s:
            raise ValueError(f"sensor_wait_s: {self.sensor_wait_s * 1e6:g} us must be shorter than period_s "
                             f"({period_us:g} us): the cycle's work comes after the wait")
        if self.realtime.spin_s > self.period_s / 2:
            raise ValueError(f"realtime.spin_s: {self.realtime.spin_s * 1e6:g} us is more than half of period_s "
                             f"({period_us:g} us); spinning most of a period under SCHED_FIFO meets the kernel's RT throttle")
        return self


class Safety(_Section):
    soft_limits_m: tuple[float, float] = (-0.5, 0.5)
    braking_mps2: float = Field(50.0, gt=0)      # assumed deceleration for the braking margin
    following_error_m: float = Field(0.05, gt=0)
    stale_cycles: int = Field(10, ge=1)
    pressure_range_pa: tuple[float, float] = (0.3e5, 8.0e5)
    heartbeat_timeout_s: float = Field(0.3, gt=0)

    @model_validator(mode="after")
    def _ordered(self) -> Safety:
        if self.soft_limits_m[0] >= self.soft_limits_m[1]:
            raise ValueError("soft_limits_m: must be [lower, upper] with lower < upper")
        if self.pressure_range_pa[0] >= self.pressure_range_pa[1]:
            raise ValueError("pressure_range_pa: must be [low, high] with low < high")
        return self


class Nodes(_Section):
    rig: int = Field(0x01, ge=1, le=127)
    encoder: int = Field(0x10, ge=1, le=127)
    pressures: int = Field(0x20, ge=1, le=127)
    valve_a: int = Field(0x30, ge=1, le=127)
    valve_b: int = Field(0x31, ge=1, le=127)


class Can(BaseModel):
    """python-can's own arguments; any other key is passed to can.Bus unchanged."""

    model_config = ConfigDict(extra="allow", frozen=True)
    interface: str | None = None
    channel: str | int | None = None
    bitrate: int | None = Field(1_000_000, gt=0)
    nodes: Nodes = Nodes()
    heartbeat_period_s: float = Field(0.1, gt=0)

    def bus_kwargs(self) -> dict[str, Any]:
        kwargs = {k: v for k, v in self.model_dump().items() if k not in ("nodes", "heartbeat_period_s")}
        return {k: v for k, v in kwargs.items() if v is not None}


class Device(_Section):
    """Which driver a device gets: its CiA profile (EDS, SDO bring-up) or `dbc` (cyclic frames only, no SDO)."""

    driver: Literal["cia406", "cia404", "cia408", "dbc"]
    eds: str | None = None                 # None: the driver's EDS in drivers/


class Devices(_Section):
    encoder: Device = Device(driver="cia406")
    pressures: Device = Device(driver="cia404")
    valve_a: Device = Device(driver="cia408")
    valve_b: Device = Device(driver="cia408")
    allow_without_sdo: bool = False        # true: `dbc` devices (no SDO) are allowed, with a warning
    rpdo_deadline_s: float = Field(0.01, gt=0, le=65.535)          # valves' RPDO event timer 0x1400:05 (ms on the bus)
    consumer_heartbeat_s: float = Field(0.3, gt=0, le=65.535)      # valves' consumer time for the rig, 0x1016
    sdo_timeout_s: float = Field(0.3, gt=0)

    @model_validator(mode="after")
    def _drivers_fit_roles(self) -> Devices:
        fits = {"encoder": "cia406", "pressures": "cia404", "valve_a": "cia408", "valve_b": "cia408"}
        for role, profile in fits.items():
            driver = getattr(self, role).driver
            if driver not in (profile, "dbc"):
                raise ValueError(f"{role}.driver: {driver} is not a driver for the {role} (use {profile} or dbc)")
        return self


class Calibration(_Section):
    encoder_zero_counts: int = 0
    valve_null_offset_m: float = 0.0


class Logging(_Section):
    enabled: bool = True
    directory: str = "runs"
    name: str | None = None                # file stem; default: date-time and controller


class Simulate(_Section):
    sensors: Literal["ideal", "modelled"] = "ideal"
    substep_s: float = Field(2.5e-4, gt=0)


class RigConfig(_Section):
    plant: Plant = Plant()
    emulator: Emulator = Emulator()
    controller: Controller = Controller()
    estimator: Estimator = Estimator()
    trajectory: Trajectory = Trajectory()
    loop: Loop = Loop()
    safety: Safety = Safety()
    can: Can = Can()
    devices: Devices = Devices()
    calibration: Calibration = Calibration()
    logging: Logging = Logging()
    simulate: Simulate = Simulate()

    @model_validator(mode="after")
    def _limits_inside_cylinder(self) -> RigConfig:
        half = self.plant.stroke_m / 2
        lo, hi = self.safety.soft_limits_m
        if lo < -half or hi > half:
            raise ValueError(
                f"safety.soft_limits_m: [{lo:g}, {hi:g}] lies outside the cylinder (+-{half:g} m = plant.stroke_m/2)"
            )
        return self

    def true_plant(self) -> Plant:
        """The plant the emulator or simulation integrates: plant.* with emulator.plant.* on top."""
        merged = _deep_merge(self.plant.model_dump(), self.emulator.plant)
        return _validate(Plant, merged, prefix="emulator.plant")


# ------------------------------------------------------------------ loading


def load_config(path: str | Path | None, overrides: list[str] | None = None) -> RigConfig:
    """Read YAML (or defaults when path is None), apply KEY=VALUE overrides, validate."""
    raw: dict[str, Any] = {}
    if path is not None:
        raw = _read_yaml(Path(path))
    for item in overrides or []:
        _apply_override(raw, item)
    config = _validate(RigConfig, raw)
    config.true_plant()  # surface emulator.plant errors now, not mid-run
    return config


def config_to_yaml(config: RigConfig) -> str:
    """The fully resolved config, as written into every log."""
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark else ""
        raise ConfigError(f"{path}:{where} is not valid YAML ({getattr(exc, 'problem', exc)})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of sections")
    return data


def _apply_override(raw: dict[str, Any], item: str) -> None:
    key, sep, text = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. controller.name=eq19")
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        value = text
    node = raw
    parts = key.strip().split(".")
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"--set {key}: {part} is not a section")
        node = child
    node[parts[-1]] = value


def _deep_merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _validate(model: type[BaseModel], raw: dict[str, Any], prefix: str = "") -> Any:
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(_one_line(exc, model, prefix)) from None


def _one_line(exc: ValidationError, model: type[BaseModel], prefix: str) -> str:
    error = exc.errors()[0]
    loc = [str(part) for part in error["loc"]]
    key = ".".join(([prefix] if prefix else []) + loc) or prefix or "config"
    if error["type"] == "extra_forbidden":
        hint = _close_key(model, loc)
        return f"{key}: unknown key" + (f" (did you mean {hint}?)" if hint else "")
    message = error["msg"].removeprefix("Value error, ")
    if error["type"] == "value_error":
        # Model-level checks name their own sub-key first: "poles: must be ...".
        sub_key, sep, rest = message.partition(": ")
        if sep and re.fullmatch(r"[\w.]+", sub_key):
            return f"{'.'.join(([prefix] if prefix else []) + loc + [sub_key])}: {rest}"
    value = error.get("input")
    if error["type"].endswith("_parsing") and isinstance(value, str) and any(c.isalpha() for c in value):
        message += "; write a plain number in the unit the key names (SI)"
    shown = "" if error["type"] in ("value_error", "missing") or isinstance(value, dict) else f" (got {value!r})"
    return f"{key}: {message}{shown}"


def _close_key(model: type[BaseModel], loc: list[str]) -> str | None:
    """Suggest the nearest valid key for a typo, walking the model along loc."""
    current: Any = model
    for part in loc[:-1]:
        field = getattr(current, "model_fields", {}).get(part)
        if field is None or not isinstance(field.annotation, type) or not issubclass(field.annotation, BaseModel):
            return None
        current = field.annotation
    names = list(getattr(current, "model_fields", {}))
    match = difflib.get_close_matches(loc[-1], names, n=1)
    return ".".join(loc[:-1] + [match[0]]) if match else None
