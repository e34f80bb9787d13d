"""The rig config's sections: every key, its unit in its name (``mass_kg``, ``supply_pa``), its default and bounds.

Values are plain numbers in SI units. Unknown keys, wrong types and impossible values stop
with one line naming the key and why (`ConfigError`), before any bus is touched: each key is
checked from its declaration (`rig.config.validation`); a safety limit also has an ordinary
bound (`rig.config.widening`); files and --set overrides are read by `rig.config.loading`.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, get_args

import yaml
from pydantic import ConfigDict, Field, create_model, field_validator, model_validator

from controllers.params import parameters
from controllers.registry import LAWS, Law, law_named
from drivers import catalogue
from drivers.catalogue import Role
from rig.config.loading import _deep_merge, read_raw
from rig.config.validation import ConfigError, _free_form_error, _Section, _validate
from rig.config.widening import check_cross_ordinary, check_field_ordinary, check_widen_names, safety_limit

# CANopen carries heartbeat producer and consumer times as 16-bit milliseconds (CiA 301 0x1016/0x1017).
CAN_TIME_MIN_S = 1.0e-3
CAN_TIME_MAX_S = 65.535
MAX_RUN_S = 24 * 3600.0
MAX_RUN_CYCLES = 4_000_000     # each cycle record (~1 KB) stays in memory until the run's summary: 66 min at 1 kHz
ARM_TIMEOUT_S = 2.0           # how long the loop waits for fresh sensors when arming (rig.loop.LoopSettings)


# --------------------------------------------------------------------------- plant


class InitialState(_Section):
    position_m: float = Field(-0.5, ge=-10, le=10)
    velocity_mps: float = Field(0.0, ge=-10, le=10)
    pressure_a_pa: float = Field(4.5e5, ge=1e3, le=1e7)   # absolute
    pressure_b_pa: float = Field(4.2e5, ge=1e3, le=1e7)


ForcePoint = tuple[Annotated[float, Field(ge=-10, le=10)], Annotated[float, Field(ge=0, le=1e5)]]
ForceProfile = Annotated[list[ForcePoint], Field(min_length=1, max_length=10_000)]


class Friction(_Section):
    static_n: float = Field(0.0, ge=0, le=1e5)
    coulomb_n: float = Field(0.0, ge=0, le=1e5)
    viscous_nspm: float = Field(15.0, ge=0, le=1e6)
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
            if xs != sorted(xs) or len(set(xs)) != len(xs):
                raise ValueError(f"{name}: positions must be strictly increasing")
        return self


class Valve(_Section):
    layout: Literal["five_port", "two_three_port"] = "five_port"
    max_spool_m: float = Field(1.0e-3, ge=1e-5, le=0.05)
    port_width_m: float = Field(8.0e-3, ge=1e-5, le=0.5)
    port_width_b_m: float | None = Field(None, ge=1e-5, le=0.5)   # two-valve rigs: valve B if it differs
    time_constant_s: float = Field(0.0, ge=0, le=1.0)
    null_offset_m: float = Field(0.0, ge=-0.05, le=0.05)
    dead_band_m: float = Field(0.0, ge=0, le=0.05)

    @model_validator(mode="after")
    def _within_the_spool(self) -> Valve:
        if abs(self.null_offset_m) >= self.max_spool_m:
            raise ValueError("null_offset_m: must be smaller than max_spool_m in magnitude")
        if self.dead_band_m >= self.max_spool_m:
            raise ValueError("dead_band_m: must be smaller than max_spool_m")
        return self


class Plant(_Section):
    mass_kg: float = Field(10.0, ge=0.01, le=1e4)     # 10 g: the lightest piston and rod
    bore_m: float = Field(0.032, ge=1e-3, le=1.0)          # 1 mm: below any cylinder made
    rod_m: float = Field(0.0, ge=0, le=1.0)            # 0: rodless (A_a = A_b)
    stroke_m: float = Field(1.0, gt=0, le=20.0)
    dead_length_m: float = Field(0.10, ge=1e-3, le=10.0)   # ports and tubing: never under 1 mm of bore
    supply_pa: float = Field(6.0e5, gt=0, le=5e6)      # 50 bar: past any pneumatic valve's rating
    exhaust_pa: float = Field(1.0e5, ge=1e4, le=5e6)   # absolute; 0.1 bar is already a good vacuum
    temperature_k: float = Field(293.0, ge=150, le=600)
    discharge_coefficient: float = Field(0.8, ge=0.05, le=1)
    heat_ratio: float = Field(1.4, gt=1, le=1.7)       # 1.67 for a monatomic gas is the physical ceiling
    gas_constant_jpkgk: float = Field(287.0, ge=50, le=5000)   # SF6 57 to hydrogen 4124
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
        for name in ("static_profile", "coulomb_profile"):
            profile = getattr(self.friction, name) or []
            if any(abs(x) > self.stroke_m / 2 for x, _ in profile):
                raise ValueError(f"friction.{name}: positions must lie within +-stroke_m/2 = +-{self.stroke_m / 2:g} m")
        return self


# ------------------------------------------------------------------ emulator


class Sensors(_Section):
    encoder_resolution_m: float = Field(1.0e-6, ge=1e-9, le=1e-2)
    encoder_zero_counts: int = Field(0, ge=-(2**31), le=2**31 - 1)
    pressure_offset_pa: float = Field(0.0, ge=-1e6, le=1e6)
    pressure_noise_pa: float = Field(0.0, ge=0, le=1e6)
    seed: int = Field(0, ge=0, le=2**32 - 1)


class Faults(_Section):
    """Fault injection for the emulator (times of model time, from the rig's arming on; null = never)."""

    drop_rate: float = Field(0.0, ge=0, le=1)
    drop_after_s: float = Field(0.0, ge=0, le=MAX_RUN_S)    # the drops start then (0: from the first SYNC)
    latency_s: float = Field(0.0, ge=0, le=1.0)
    latency_after_s: float = Field(0.0, ge=0, le=MAX_RUN_S)  # the latency starts then (0: from the first SYNC)
    stuck_encoder_after_s: float | None = Field(None, ge=0, le=MAX_RUN_S)
    noisy_pressure_pa: float = Field(0.0, ge=0, le=1e6)
    stuck_valve_after_s: float | None = Field(None, ge=0, le=MAX_RUN_S)
    heartbeat_silence_after_s: float | None = Field(None, ge=0, le=MAX_RUN_S)
    reversed_valve: bool = False                   # valve wired the other way round (A and B swapped)
    # A device goes bus-off (sends and hears nothing), and is back after bus_off_for_s of wall time
    # (null: never) with its boot-up message, pre-operational (plant_emulator/faults.py).
    bus_off_after_s: float | None = Field(None, ge=0, le=MAX_RUN_S)
    bus_off_for_s: float | None = Field(None, ge=0, le=3600.0)
    bus_off_device: Literal["encoder", "pressures", "valve_a", "valve_b"] = "encoder"
    # A node floods this id (0x002..0x07F: outranks every frame of ours) from the rig's arming on.
    babbling_id: int | None = Field(None, ge=0x002, le=0x07F)
    babbling_rate_hz: float = Field(1000.0, gt=0, le=20_000.0)
    seed: int = Field(0, ge=0, le=2**32 - 1)       # the drop and extra-noise draws (reproducible runs)


class Emulator(_Section):
    # Partial plant section: the "true" plant differs from the controller's model here.
    plant: dict[str, Any] = Field(default_factory=dict)
    sensors: Sensors = Sensors()
    faults: Faults = Faults()
    substep_s: float = Field(2.5e-4, ge=1e-7, le=0.1)
    # The valve's consumer timeout for the rig's heartbeat (a safety of the valve itself).
    heartbeat_timeout_s: float = Field(0.3, ge=CAN_TIME_MIN_S, le=CAN_TIME_MAX_S)
    # CANopen devices boot into pre-operational and wait for NMT start; true = self-starting devices.
    start_operational: bool = False
    idle_step_s: float = Field(1.0e-3, ge=1e-5, le=0.1)   # real time: advance the model at least this often
    # Test hooks for `rig bus scan`: roles the emulator does not impersonate, and 0x1000 values it reports instead.
    absent: list[Role] = Field(default_factory=list)
    device_types: dict[Role, Annotated[int, Field(ge=0, le=2**32 - 1)]] = Field(default_factory=dict)


# ---------------------------------------------------------------- controller


class Estimator(_Section):
    """Velocity and acceleration from encoder position (used whenever sensors are real or modelled)."""

    kind: Literal["observer", "polyfit"] = "observer"
    bandwidth_rad_s: float = Field(150.0, gt=0, le=1e5)
    window: int = Field(31, ge=4, le=10_001)


Pole = Annotated[float, Field(ge=-1e4, le=1e4)]


class Observer(_Section):
    """controller.friction_compensation=observer: force observer + holding (null = derived from the plant)."""

    model: Literal["coulomb", "lumped"] = "coulomb"    # lumped: d^ a random walk only (the comparison)
    bandwidth_rad_s: float | None = Field(None, gt=0)   # null: 8x the fastest pole, at most 0.35 / loop.period_s
    hold: bool = True                                    # at rest on target: keep still instead of hunting
    hold_window_m: float = Field(5.0e-5, gt=0, le=0.01)  # the target window of a positioner (+-); wider is no positioning


def _law_section(law: Law) -> type[_Section]:
    """controller.<law key>: the law's own parameters, default and bounds as its parameter dataclass declares them."""
    fields: dict[str, Any] = {}
    for p in parameters(law.params) if law.params is not None else ():
        b = p.bounds
        fields[p.name] = (p.annotation, Field(p.default, description=b.doc or None, gt=b.gt, ge=b.ge, lt=b.lt, le=b.le))
    doc = f"controller.{law.key}.*: the parameters of the law {law.key} alone. {law.summary}".rstrip(". ") + "."
    return create_model(f"{law.key.capitalize()}Params", __base__=_Section, __doc__=doc, **fields)


_LAW_SECTIONS: dict[str, type[_Section]] = {key: _law_section(law) for key, law in LAWS.items()}


class ControllerCommon(_Section):
    """The keys every law shares; each law's own parameters are the sections controller.<law key>.*."""

    name: str = Field("eq16", min_length=1, max_length=100)
    friction_compensation: Literal[False, "paper", "observer"] = False   # true = paper (Section 6)
    observer: Observer = Observer()
    poles: list[Pole] = Field(default_factory=lambda: [-15.0, -15.0, -15.0], min_length=3, max_length=3)
    kappa: float = Field(100.0, gt=0, le=1e6)     # 0 would turn the compensation off: friction_compensation false says that
    x1max_m: float = Field(0.5, gt=0, le=20)

    @field_validator("friction_compensation", mode="before")
    @classmethod
    def _true_is_paper(cls, value: Any) -> Any:
        return "paper" if value is True else value

    @model_validator(mode="after")
    def _stable(self) -> ControllerCommon:
        if any(p >= 0 for p in self.poles):
            raise ValueError("poles: must all be negative (rad/s) for a stable error dynamics")
        return self

    def law_params(self) -> dict[str, dict[str, Any]]:
        """Each law's own parameters by its key, as controllers.registry.ControllerSettings takes them."""
        return {key: getattr(self, key).model_dump() for key in _LAW_SECTIONS}

    @classmethod
    def unknown_key_hint(cls, where: str, rest: list[str]) -> str | None:
        """A law's parameter written where it does not belong: name the law(s) that own it."""
        if len(rest) == 1 and rest[0] not in _LAW_SECTIONS:
            other = law_named(rest[0])
            if other is not None:
                return f"{rest[0]} is another name of the law {other.key}: its parameters are {where}.{other.key}.*"
            owners = _owners(rest[0])
            if owners:
                return (f"{rest[0]} is a parameter of {_laws(owners)}: "
                        f"write {where}.{owners[0]}.{rest[0]}")
        if len(rest) == 2 and rest[0] in _LAW_SECTIONS:
            law, key = rest
            owners = [owner for owner in _owners(key) if owner != law]
            own = ", ".join(_LAW_SECTIONS[law].model_fields)
            if owners:
                return (f"{key} belongs to {_laws(owners)} ({where}.{owners[0]}.{key}), not to {law}"
                        + (f" (whose parameters are {own})" if own else " (which has no parameters of its own)"))
            if not own:
                return f"the law {law} has no parameters of its own"
        return None


def _laws(keys: list[str]) -> str:
    return f"the law {keys[0]}" if len(keys) == 1 else f"the laws {', '.join(keys[:-1])} and {keys[-1]}"


def _owners(key: str) -> list[str]:
    """The laws that have a parameter of this name."""
    return [law for law, section in _LAW_SECTIONS.items() if key in section.model_fields]


# controller.*: the shared keys and one section per law of controllers.registry.LAWS (a new law adds its own).
_CLASHES = sorted(set(_LAW_SECTIONS) & set(ControllerCommon.model_fields))
if _CLASHES:
    raise RuntimeError(f"controllers.registry.LAWS: law key {', '.join(_CLASHES)} is already a controller.* key")
if TYPE_CHECKING:
    Controller = ControllerCommon
else:
    Controller = create_model(
        "Controller", __base__=ControllerCommon, __doc__=ControllerCommon.__doc__,
        **{key: (section, Field(default_factory=section)) for key, section in _LAW_SECTIONS.items()})


class Approach(_Section):
    """Before tracking: the move from where the piston is to the trajectory's start (a jerk-limited double S)."""

    enabled: bool = True     # false: refuse to start away from the trajectory's start (as `rig run --no-approach`)
    max_velocity_mps: float = Field(0.25, gt=0, le=10)
    max_acceleration_mps2: float = Field(1.0, gt=0, le=1000)
    max_jerk_mps3: float = Field(10.0, gt=0, le=1e5)
    settle_s: float = Field(0.2, ge=0, le=60)      # hold at the start before tracking: the approach's lag dies out
    tolerance_m: float = Field(1.0e-3, ge=0, le=0.1)   # closer than this to the start: no approach


class Trajectory(_Section):
    kind: Literal["cosine", "point_to_point", "sine", "segments"] = "cosine"
    duration_s: float = Field(2.0, gt=0, le=MAX_RUN_S)
    amplitude_m: float = Field(0.5, ge=0, le=10)
    period_s: float = Field(4.0, ge=1e-3, le=MAX_RUN_S)
    offset_m: float = Field(0.0, ge=-10, le=10)
    start_m: float = Field(0.0, ge=-10, le=10)
    end_m: float = Field(0.0, ge=-10, le=10)
    segments: list[dict[str, Any]] = Field(default_factory=list, max_length=10_000)
    hold_s: float = Field(0.0, ge=0, le=MAX_RUN_S)       # run on after the trajectory ends, holding its end
    approach: Approach = Approach()

    def length_s(self) -> float:
        """How long the trajectory runs: duration_s, or for segments the sum of theirs (the run-length checks)."""
        if self.kind != "segments":
            return self.duration_s
        durations = [seg.get("duration_s") for seg in self.segments]
        return float(sum(d for d in durations if isinstance(d, (int, float)) and not isinstance(d, bool) and d > 0))


# -------------------------------------------------------------- loop, safety, bus


class Realtime(_Section):
    """Real time by default (as ros2_control): each option refused is one warning, and the run goes on."""

    enabled: bool = True                   # false: ask for none of the options below (gc stays enabled)
    sched_fifo: bool = True
    priority: int = Field(50, ge=1, le=99)            # rig run's loop
    emulator_priority: int = Field(40, ge=1, le=99)   # rig emulate: below the loop, which comes first
    # One CPU each; auto: with 2+ CPUs the loop takes the last, the emulator the first; null: not pinned.
    cpu: int | Literal["auto"] | None = Field("auto", union_mode="left_to_right")
    emulator_cpu: int | Literal["auto"] | None = Field("auto", union_mode="left_to_right")
    lock_memory: bool = True
    gc: Literal["enabled", "frozen", "disabled"] = "frozen"
    spin_s: float = Field(2.0e-4, ge=0, le=0.05)    # sleep to this long before the deadline, then spin

    @model_validator(mode="after")
    def _cpus_exist(self) -> Realtime:
        for name in ("cpu", "emulator_cpu"):
            value = getattr(self, name)
            if isinstance(value, int) and not 0 <= value <= 4095:
                raise ValueError(f"{name}: a CPU number is 0 to 4095, got {value}")
        return self


class Loop(_Section):
    # 10 kHz to 10 Hz: below 100 us a cycle cannot hear its sensors on a CAN bus; above 0.1 s no
    # pneumatic axis is under control.
    period_s: float = Field(1.0e-3, ge=1e-4, le=0.1)
    sensor_wait_s: float = Field(7.0e-4, ge=0, le=0.1)   # wait at most this long for a cycle's sensor frames
    overrun_trip_after: int = Field(0, ge=0, le=1_000_000)   # consecutive overruns that trip; 0 = count only
    arm_fresh_cycles: int = Field(1, ge=1, le=100_000)   # cycles with every sensor fresh before the valve is commanded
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
        arm_s = self.arm_fresh_cycles * self.period_s
        if arm_s > ARM_TIMEOUT_S / 2:
            raise ValueError(f"arm_fresh_cycles: {self.arm_fresh_cycles} cycles of period_s take {arm_s:g} s, more "
                             f"than half of the {ARM_TIMEOUT_S:g} s the loop waits for fresh sensors when arming")
        return self


PressureBound = Annotated[float, Field(ge=0, le=1e7)]


class Safety(_Section):
    soft_limits_m: tuple[Annotated[float, Field(ge=-10, le=10)], Annotated[float, Field(ge=-10, le=10)]] = (-0.5, 0.5)
    # Assumed deceleration for the braking margin: a larger one shrinks the margin toward none.
    braking_mps2: float = safety_limit(50.0, ge=0.01, le=1e4, ordinary_le=2000.0)   # below: nothing stops in a stroke
    following_error_m: float = safety_limit(0.05, gt=0, le=20)   # also below the soft-limit span (RigConfig)
    stale_cycles: int = safety_limit(10, ge=1, le=100_000)        # also at most 0.2 s of cycles (CROSS_ORDINARY)
    # Unset: 0.3 bar to plant.supply_pa + 2 bar (8 bar at the paper's 6; RigConfig._pressure_range_from_supply).
    pressure_range_pa: tuple[PressureBound, PressureBound] = (0.3e5, 8.0e5)
    # The rig's consumer time for every device's heartbeat.
    heartbeat_timeout_s: float = safety_limit(0.3, ge=CAN_TIME_MIN_S, le=CAN_TIME_MAX_S, ordinary_le=1.0)
    # Trip when the bus carries more than this fraction of its bit rate over 0.1 s (a babbling node;
    # the rig's own frames are 40-51 % at 1 kHz); null: never.
    max_bus_load: float | None = Field(0.8, gt=0, le=1.0)
    # Safety keys allowed past their ordinary bound (never past the hard one); each run logs them.
    widen: list[str] = Field(default_factory=list, max_length=20)

    @model_validator(mode="after")
    def _ordered(self) -> Safety:
        if self.soft_limits_m[0] >= self.soft_limits_m[1]:
            raise ValueError("soft_limits_m: must be [lower, upper] with lower < upper")
        if self.pressure_range_pa[0] >= self.pressure_range_pa[1]:
            raise ValueError("pressure_range_pa: must be [low, high] with low < high")
        check_widen_names(self, self.widen)
        check_field_ordinary(self, self.widen)
        return self


PRESSURE_RANGE_MARGIN_PA = 2.0e5   # above the supply: a closed chamber compressed by the load, a transmitter's overshoot


class Nodes(_Section):
    rig: int = Field(0x01, ge=1, le=127)
    encoder: int = Field(0x10, ge=1, le=127)
    pressures: int = Field(0x20, ge=1, le=127)
    valve_a: int = Field(0x30, ge=1, le=127)
    valve_b: int = Field(0x31, ge=1, le=127)

    @model_validator(mode="after")
    def _unique(self) -> Nodes:
        seen: dict[int, str] = {}
        for name in type(self).model_fields:
            node = getattr(self, name)
            if isinstance(node, int) and node in seen:
                raise ValueError(f"{name}: node id {node} is already {seen[node]}'s; every node id on the bus must differ")
            seen[node] = name
        return self


class Can(_Section):
    """python-can's own arguments; any other key is passed to can.Bus unchanged."""

    model_config = ConfigDict(extra="allow")
    interface: str | None = Field(None, min_length=1, max_length=100)
    channel: str | int | None = None
    bitrate: int | None = Field(1_000_000, ge=5_000, le=1_000_000)   # CAN's nominal bit rate tops out at 1 Mbit/s
    nodes: Nodes = Nodes()
    # The rig's heartbeat and the devices' (emulator): CANopen's 16-bit milliseconds.
    heartbeat_period_s: float = Field(0.1, ge=CAN_TIME_MIN_S, le=CAN_TIME_MAX_S)
    # Before its first frame the rig listens this long for another master (null: two heartbeat periods; 0: not).
    master_listen_s: float | None = Field(None, ge=0, le=10.0)

    @model_validator(mode="after")
    def _extra_values(self) -> Can:
        error = _free_form_error(self.model_extra or {})
        if error:
            raise ValueError(error)
        if isinstance(self.channel, str) and (not self.channel.strip() or "\0" in self.channel):
            raise ValueError(f"channel: {self.channel!r} names no channel")
        return self

    def bus_kwargs(self) -> dict[str, Any]:
        kwargs = {k: v for k, v in self.model_dump().items() if k not in ("nodes", "heartbeat_period_s", "master_listen_s")}
        return {k: v for k, v in kwargs.items() if v is not None}


class Device(_Section):
    """Which driver a device gets: a driver of its role in drivers.catalogue (EDS, SDO bring-up) or `dbc`
    (cyclic frames only, no SDO). Devices checks the name against the role."""

    driver: str = Field(min_length=1, max_length=64)
    eds: str | None = Field(None, min_length=1, max_length=4096)   # None: the driver's EDS in drivers/
    # true: its TPDO ends with the SYNC-counter byte (object 0x2000, as the emulator's devices and the
    # EDS in drivers/ map it); false: a catalogue device that cannot map it sends the frame one byte
    # short, and the SYNC each frame answers is told by when it arrived (the bus must timestamp frames)
    sync_counter: bool = True


class Devices(_Section):
    """One field per role of drivers.catalogue (tests/drivers/test_catalogue.py keeps them the same),
    each defaulting to its role's first driver there."""

    encoder: Device = Device(driver=catalogue.default_driver("encoder"))
    pressures: Device = Device(driver=catalogue.default_driver("pressures"))
    valve_a: Device = Device(driver=catalogue.default_driver("valve_a"))
    valve_b: Device = Device(driver=catalogue.default_driver("valve_b"))
    allow_without_sdo: bool = False        # true: `dbc` devices (no SDO) are allowed, with a warning
    # valves' RPDO event timer 0x1400:05 and consumer time for the rig 0x1016: ms on the bus.
    # rpdo_deadline_s null: safety.stale_cycles loop periods (10 ms at 1 kHz by default)
    rpdo_deadline_s: float | None = Field(None, ge=CAN_TIME_MIN_S, le=CAN_TIME_MAX_S)
    consumer_heartbeat_s: float = Field(0.3, ge=CAN_TIME_MIN_S, le=CAN_TIME_MAX_S)
    sdo_timeout_s: float = Field(0.3, gt=0, le=10.0)

    @model_validator(mode="before")
    @classmethod
    def _role_profile_by_default(cls, raw: Any) -> Any:
        """`devices.encoder.sync_counter: false` alone keeps the role's default driver."""
        if isinstance(raw, dict):
            raw = {role: {"driver": catalogue.default_driver(role), **value}
                   if role in catalogue.ROLES and isinstance(value, dict) and "driver" not in value else value
                   for role, value in raw.items()}
        return raw

    @model_validator(mode="after")
    def _drivers_fit_roles(self) -> Devices:
        for role in catalogue.ROLES:
            try:
                catalogue.driver(role, getattr(self, role).driver)
            except ValueError as exc:
                raise ValueError(f"{role}.driver: {exc}") from None
        return self


class Calibration(_Section):
    encoder_zero_counts: int = Field(0, ge=-(2**31), le=2**31 - 1)
    valve_null_offset_m: float = Field(0.0, ge=-0.05, le=0.05)


_PLAIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,199}")


class Logging(_Section):
    enabled: bool = True
    directory: str = Field("runs", min_length=1, max_length=4096)
    name: str | None = None                # file stem; default: date-time and controller

    @model_validator(mode="after")
    def _plain(self) -> Logging:
        if "\0" in self.directory:
            raise ValueError("directory: must not contain a NUL byte")
        if self.name is not None and (not _PLAIN_NAME.fullmatch(self.name) or ".." in self.name):
            raise ValueError(f"name: {self.name!r} must be a plain file name (letters, digits, . _ + -; no path, "
                             "no '..'); put the folder in logging.directory")
        return self


class Simulate(_Section):
    sensors: Literal["ideal", "modelled"] = "ideal"
    substep_s: float = Field(2.5e-4, ge=1e-7, le=0.1)
    # The plant's integrator: numba (fast steps, ~1 s to load once per process), plain python
    # (no start-up), or auto: python until its measured cost says numba pays (plant_emulator.plant.RentOrBuy).
    plant_kernel: Literal["auto", "numba", "python"] = "auto"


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
    # What `rig commission` measured behind a calibration overlay (noise, fit residuals, dates,
    # device identities): carried into every log with the config, never read by the loop.
    commissioning: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _one_valve_layout(self) -> RigConfig:
        # The valves the controller drives are the plant's: a different true layout is no plant mismatch but
        # another rig (the setpoint frames would not fit its valves).
        true_valve = self.emulator.plant.get("valve")
        layout = true_valve.get("layout") if isinstance(true_valve, dict) else None
        known = get_args(Valve.model_fields["layout"].annotation)   # an unknown one: the true plant's check names it
        if layout in known and layout != self.plant.valve.layout:
            raise ValueError(f"emulator.plant.valve.layout: {layout} differs from plant.valve.layout "
                             f"({self.plant.valve.layout}); set plant.valve.layout, the one layout both share")
        return self

    @model_validator(mode="after")
    def _pressure_range_from_supply(self) -> RigConfig:
        # A fixed 8 bar would trip a 10 bar rig's full chamber and refuse a 2 bar rig's config outright.
        if "pressure_range_pa" not in self.safety.model_fields_set:
            supply = self.plant.supply_pa
            high = min(supply + PRESSURE_RANGE_MARGIN_PA, 3 * supply)
            object.__setattr__(self, "safety", self.safety.model_copy(update={"pressure_range_pa": (0.3e5, high)}))
        return self

    @model_validator(mode="after")
    def _limits_inside_cylinder(self) -> RigConfig:
        half = self.plant.stroke_m / 2
        lo, hi = self.safety.soft_limits_m
        if lo < -half or hi > half:
            raise ValueError(
                f"safety.soft_limits_m: [{lo:g}, {hi:g}] lies outside the cylinder (+-{half:g} m = plant.stroke_m/2)"
            )
        if self.safety.following_error_m >= hi - lo:
            raise ValueError(f"safety.following_error_m: {self.safety.following_error_m:g} m is not below the "
                             f"soft-limit span ({hi - lo:g} m), so it could never trip")
        check_cross_ordinary(self)
        return self

    @model_validator(mode="after")
    def _times_fit(self) -> RigConfig:
        period = self.loop.period_s
        for key, substep in (("simulate.substep_s", self.simulate.substep_s), ("emulator.substep_s", self.emulator.substep_s)):
            if substep > period or period / substep > 10_000:
                raise ValueError(f"{key}: {substep:g} s must lie between loop.period_s / 10000 and loop.period_s "
                                 f"({period:g} s)")
        beat = self.can.heartbeat_period_s
        for key, timeout in (("safety.heartbeat_timeout_s", self.safety.heartbeat_timeout_s),
                             ("emulator.heartbeat_timeout_s", self.emulator.heartbeat_timeout_s),
                             ("devices.consumer_heartbeat_s", self.devices.consumer_heartbeat_s)):
            if timeout <= beat:
                raise ValueError(f"{key}: {timeout:g} s must exceed can.heartbeat_period_s ({beat:g} s), "
                                 "or every heartbeat arrives late")
        if beat < period:
            raise ValueError(f"can.heartbeat_period_s: {beat:g} s is shorter than loop.period_s ({period:g} s); "
                             "the rig sends its heartbeat from the loop")
        if self.trajectory.kind != "segments" and self.trajectory.duration_s < period:
            raise ValueError(f"trajectory.duration_s: {self.trajectory.duration_s:g} s is shorter than one "
                             f"loop.period_s ({period:g} s)")
        run_s = self.trajectory.length_s() + self.trajectory.hold_s
        key = "trajectory.segments" if self.trajectory.kind == "segments" else "trajectory.duration_s"
        if run_s > MAX_RUN_S:
            raise ValueError(f"{key}: {run_s:g} s (with hold_s) is longer than a run may be ({MAX_RUN_S:g} s)")
        if run_s / period > MAX_RUN_CYCLES:
            raise ValueError(f"{key}: {run_s:g} s (with hold_s) at loop.period_s {period:g} s is "
                             f"{run_s / period:.3g} cycles, more than the {MAX_RUN_CYCLES:.0e} a run may hold in memory (about 1 KB each)")
        self._approach_fits(run_s, period)
        return self

    def _approach_fits(self, run_s: float, period: float) -> None:
        """The longest approach (across the whole stroke) and the run must fit in what a run may hold;
        tiny approach limits otherwise make a run that never starts tracking (and fills the memory)."""
        from controllers.trajectories import JerkLimitedMove

        approach = self.trajectory.approach
        if not approach.enabled:
            return
        half = self.plant.stroke_m / 2.0
        try:
            move_s = JerkLimitedMove(-half, half, approach.max_velocity_mps, approach.max_acceleration_mps2,
                                     approach.max_jerk_mps3).duration_s + approach.settle_s
        except (ArithmeticError, ValueError):    # limits so small the profile's arithmetic overflows
            move_s = math.inf
        if move_s > MAX_RUN_S or (move_s + run_s) / period > MAX_RUN_CYCLES:
            raise ValueError(f"trajectory.approach: a move across the stroke ({self.plant.stroke_m:g} m) at "
                             f"max_velocity_mps {approach.max_velocity_mps:g}, max_acceleration_mps2 "
                             f"{approach.max_acceleration_mps2:g}, max_jerk_mps3 {approach.max_jerk_mps3:g} takes "
                             f"{move_s:.3g} s: with the run, more than the {MAX_RUN_CYCLES:.0e} cycles a run may "
                             "hold; raise these limits")

    def true_plant(self) -> Plant:
        """The plant the emulator or simulation integrates: plant.* with emulator.plant.* on top."""
        merged = _deep_merge(self.plant.model_dump(), self.emulator.plant)
        return _validate(Plant, merged, prefix="emulator.plant")

    def widened_limits(self) -> list[str]:
        """One line per safety key allowed past its ordinary bound (logged at the start of every run)."""
        return [f"safety.{name} = {getattr(self.safety, name)} is allowed past its ordinary bound by safety.widen"
                for name in self.safety.widen]


def check_duration(duration_s: Any, key: str = "--duration") -> float | None:
    """A run length from the command line: None, or a finite number of seconds in (0, MAX_RUN_S]."""
    if duration_s is None:
        return None
    try:
        value = float(duration_s)
    except (TypeError, ValueError):
        raise ConfigError(f"{key}: must be a number of seconds (got {duration_s!r})") from None
    if not math.isfinite(value) or not 0 < value <= MAX_RUN_S:
        raise ConfigError(f"{key}: must be a finite number of seconds > 0 and <= {MAX_RUN_S:g} (got {duration_s})")
    return value


def check_run_length(config: RigConfig, duration_s: float | None) -> None:
    """--duration at the loop's period must fit in what a run may hold in memory."""
    if duration_s is not None and duration_s / config.loop.period_s > MAX_RUN_CYCLES:
        raise ConfigError(f"--duration: {duration_s:g} s at loop.period_s {config.loop.period_s:g} s is "
                          f"{duration_s / config.loop.period_s:.3g} cycles, more than the {MAX_RUN_CYCLES:.0e} a run "
                          "may hold in memory (about 1 KB each)")


# ------------------------------------------------------- the whole config from files


def load_config(path: str | Path | None, overrides: list[str] | None = None,
                calibration: str | Path | None = None) -> RigConfig:
    """Read YAML (or defaults when path is None), merge a calibration overlay, apply KEY=VALUE overrides, validate.

    The calibration file (`rig commission` writes it) is an overlay in the config's own
    nested key names, merged over the config before the --set overrides.
    """
    config = _validate(RigConfig, read_raw(path, overrides, calibration))
    config.true_plant()  # surface emulator.plant errors now, not mid-run
    return config


def config_to_yaml(config: RigConfig) -> str:
    """The fully resolved config, as written into every log."""
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)
