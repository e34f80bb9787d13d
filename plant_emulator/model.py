"""Plant parameters, state and the right-hand side of Eqs (1a)-(1d) (READING.md errata applied).

Where each number lives (one source of truth each):
- CylinderParams (pneumatics.cylinder): geometry, air, supply/exhaust, orifice constants,
  viscous coefficient Kf (viscous_nspm), spool stroke limit (max_spool_m), valve layout.
- FrictionParams: static and Coulomb magnitudes and their position profiles only.
- ValveParams: spool lag, null offset, dead band and the stuck-spool fault only.

State x = (x1 position [m], x2 velocity [m/s], x3 = Pa, x4 = Pb [Pa absolute]).
Chamber A is on the negative side: volume Aa (l/2 + x1 + Delta); B: Ab (l/2 - x1 + Delta).

    x3' = -k [x3 x2 - (R Ts / Aa) Cd C0 w_a f^(x3, u1) u1] / (l/2 + x1 + Delta)
    x4' =  k [x4 x2 + (R Ts / Ab) Cd C0 w_b f^(x4, u2) u2] / (l/2 - x1 + Delta)

with f^ = pneumatics.flow.chamber_flux (signed: reverse flow is negative)
and u1, u2 the valves' flow openings (5-port: u2 = -u1).

The hot functions read a flat float64 "packed" parameter vector (see pack_params)
and use only `math`, so the integrator compiles these very functions with numba
and scipy can call them as plain Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from plant_emulator.friction import FrictionParams, profile_value
from plant_emulator.valve import ValveParams
from pneumatics.cylinder import CylinderParams, ValveLayout
from pneumatics.flow import chamber_flux

# Packed parameter vector layout (indices are module constants: numba freezes them).
I_MASS, I_AREA_A, I_AREA_B, I_HALF_STROKE, I_DEAD_LENGTH = 0, 1, 2, 3, 4
I_SUPPLY, I_EXHAUST, I_SQRT_T, I_RT, I_CD, I_K = 5, 6, 7, 8, 9, 10
I_KF, I_WIDTH_A, I_WIDTH_B, I_CR, I_CK, I_C0, I_MAX_SPOOL, I_FIVE_PORT = 11, 12, 13, 14, 15, 16, 17, 18
I_VALVE = 19  # per valve v: I_VALVE + VALVE_STRIDE*v + (offset, band, tau, stuck flag, stuck position)
VALVE_STRIDE = 5
V_OFFSET, V_BAND, V_TAU, V_STUCK, V_STUCK_AT = 0, 1, 2, 3, 4
I_KS_START, I_KS_COUNT, I_KC_START, I_KC_COUNT = 29, 30, 31, 32
I_PROFILES = 33

MAX_VALVES = 2


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Everything the emulated plant needs.

    valve: one ValveParams for every valve, or a tuple with one per valve
    (length CylinderParams.layout.valve_count: 1 for a 5-port valve, 2 for A and B).
    """

    cylinder: CylinderParams = field(default_factory=CylinderParams)
    friction: FrictionParams = field(default_factory=FrictionParams)
    valve: ValveParams | tuple[ValveParams, ...] = field(default_factory=ValveParams)

    def __post_init__(self) -> None:
        c = self.cylinder
        positive = ("mass_kg", "area_a_m2", "area_b_m2", "stroke_m", "dead_length_m", "supply_pa",
                    "exhaust_pa", "temperature_k", "discharge_coefficient", "gas_constant",
                    "port_width_a_m", "port_width_b_m", "max_spool_m")
        for name in positive:
            value = getattr(c, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"CylinderParams.{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(c.heat_ratio) and c.heat_ratio > 1.0):
            raise ValueError(f"CylinderParams.heat_ratio must be > 1, got {c.heat_ratio!r}")
        if not (math.isfinite(c.viscous_nspm) and c.viscous_nspm >= 0.0):
            raise ValueError(f"CylinderParams.viscous_nspm must be >= 0, got {c.viscous_nspm!r}")
        if c.supply_pa <= c.exhaust_pa:
            raise ValueError(f"supply_pa ({c.supply_pa}) must exceed exhaust_pa ({c.exhaust_pa})")
        if isinstance(self.valve, tuple):
            if len(self.valve) != c.layout.valve_count:
                raise ValueError(f"layout {c.layout.value} has {c.layout.valve_count} valve(s) "
                                 f"but {len(self.valve)} ValveParams were given")
            if not all(isinstance(v, ValveParams) for v in self.valve):
                raise ValueError("PlantParams.valve must be ValveParams or a tuple of ValveParams")
        elif not isinstance(self.valve, ValveParams):
            raise ValueError("PlantParams.valve must be ValveParams or a tuple of ValveParams")
        for v in self.valves:
            if v.dead_band_m >= c.max_spool_m:
                raise ValueError(f"dead_band_m ({v.dead_band_m}) must be below max_spool_m ({c.max_spool_m})")

    @property
    def valve_count(self) -> int:
        return self.cylinder.layout.valve_count

    @property
    def valves(self) -> tuple[ValveParams, ...]:
        """One ValveParams per valve of the layout."""
        if isinstance(self.valve, tuple):
            return self.valve
        return (self.valve,) * self.valve_count


@dataclass(frozen=True, slots=True)
class PlantState:
    """A snapshot of the plant.

    spool_m: actual spool position per valve [m] (empty = every spool at 0 when used as
        an initial state). stuck: the piston is held (static friction or an end stop).
    at_stop: -1 / +1 when held against the -l/2 / +l/2 end stop, else 0.
    Plant derives stuck/at_stop itself from an initial state's position, velocity and forces.
    """

    x1: float
    x2: float
    x3: float
    x4: float
    spool_m: tuple[float, ...] = ()
    stuck: bool = False
    at_stop: int = 0


def paper_initial_state() -> PlantState:
    """x(0) of the paper: at the -l/2 stop, at rest, Pa = 4.5e5, Pb = 4.2e5."""
    return PlantState(x1=-0.5, x2=0.0, x3=4.5e5, x4=4.2e5)


def pack_params(params: PlantParams) -> np.ndarray:
    """The flat float64 vector the compiled integrator and `derivatives` read."""
    c = params.cylinder
    ks = params.friction.static_points()
    kc = params.friction.coulomb_points()
    packed = np.zeros(I_PROFILES + 2 * len(ks) + 2 * len(kc))
    packed[I_MASS] = c.mass_kg
    packed[I_AREA_A] = c.area_a_m2
    packed[I_AREA_B] = c.area_b_m2
    packed[I_HALF_STROKE] = c.half_stroke_m
    packed[I_DEAD_LENGTH] = c.dead_length_m
    packed[I_SUPPLY] = c.supply_pa
    packed[I_EXHAUST] = c.exhaust_pa
    packed[I_SQRT_T] = math.sqrt(c.temperature_k)
    packed[I_RT] = c.gas_constant * c.temperature_k
    packed[I_CD] = c.discharge_coefficient
    packed[I_K] = c.heat_ratio
    packed[I_KF] = c.viscous_nspm
    packed[I_WIDTH_A] = c.port_width_a_m
    packed[I_WIDTH_B] = c.port_width_b_m
    packed[I_CR] = c.critical_ratio
    packed[I_CK] = c.subsonic_coefficient
    packed[I_C0] = c.sonic_coefficient
    packed[I_MAX_SPOOL] = c.max_spool_m
    packed[I_FIVE_PORT] = 1.0 if c.layout is ValveLayout.FIVE_PORT else 0.0
    for v, valve in enumerate(params.valves):
        base = I_VALVE + VALVE_STRIDE * v
        packed[base + V_OFFSET] = valve.null_offset_m
        packed[base + V_BAND] = valve.dead_band_m
        packed[base + V_TAU] = valve.time_constant_s
        packed[base + V_STUCK] = 0.0 if valve.stuck_at_m is None else 1.0
        packed[base + V_STUCK_AT] = 0.0 if valve.stuck_at_m is None else valve.stuck_at_m
    start = I_PROFILES
    for header_start, header_count, points in ((I_KS_START, I_KS_COUNT, ks), (I_KC_START, I_KC_COUNT, kc)):
        n = len(points)
        packed[header_start] = start
        packed[header_count] = n
        packed[start:start + n] = [p[0] for p in points]
        packed[start + n:start + 2 * n] = [p[1] for p in points]
        start += 2 * n
    return packed


def static_friction(x1: float, p) -> float:
    """Ks(x1)."""
    return profile_value(x1, p, int(p[I_KS_START]), int(p[I_KS_COUNT]))


def coulomb_friction(x1: float, p) -> float:
    """Kc(x1)."""
    return profile_value(x1, p, int(p[I_KC_START]), int(p[I_KC_COUNT]))


def breakaway_threshold(x1: float, p) -> float:
    """The net pressure force a held piston must exceed to move: max(Ks, Kc)."""
    return max(static_friction(x1, p), coulomb_friction(x1, p))


def pressure_force(x3: float, x4: float, p) -> float:
    """Aa x3 - Ab x4: the net pressure force, positive towards +x."""
    return p[I_AREA_A] * x3 - p[I_AREA_B] * x4


def pressure_rates(x1: float, x2: float, x3: float, x4: float, open_a: float, open_b: float, p):
    """(x3', x4') of (1c)-(1d) for the flow openings open_a (u1) and open_b (u2)."""
    flux_a = chamber_flux(x3, open_a, p[I_SUPPLY], p[I_EXHAUST], p[I_SQRT_T], p[I_CR], p[I_CK], p[I_K])
    flux_b = chamber_flux(x4, open_b, p[I_SUPPLY], p[I_EXHAUST], p[I_SQRT_T], p[I_CR], p[I_CK], p[I_K])
    orifice = p[I_CD] * p[I_C0]
    mdot_a = orifice * p[I_WIDTH_A] * flux_a * open_a
    mdot_b = orifice * p[I_WIDTH_B] * flux_b * open_b
    k = p[I_K]
    reach = p[I_HALF_STROKE] + p[I_DEAD_LENGTH]
    dx3 = -k * (x3 * x2 - p[I_RT] / p[I_AREA_A] * mdot_a) / (reach + x1)
    dx4 = k * (x4 * x2 + p[I_RT] / p[I_AREA_B] * mdot_b) / (reach - x1)
    return dx3, dx4


def sliding_acceleration(x1: float, x2: float, x3: float, x4: float, direction: float, p) -> float:
    """x2' of (1b) while sliding; direction = sign of motion (at breakaway: of the pressure force)."""
    force = pressure_force(x3, x4, p) - p[I_KF] * x2 - coulomb_friction(x1, p) * direction
    return force / p[I_MASS]


def derivatives(x1: float, x2: float, x3: float, x4: float, open_a: float, open_b: float,
                held: bool, direction: float, p):
    """Right-hand side (x1', x2', x3', x4') in one friction mode (plain floats; scipy-callable).

    held: the piston is held (static friction or end stop): x1' = x2' = 0 and x2 = 0.
    direction: +-1, the Coulomb force's sign when sliding (sign of x2, or of the
    net pressure force at breakaway). open_a, open_b: flow openings u1, u2 [m]
    after the valve model (see valve.flow_opening; 5-port: open_b = -open_a).
    p: pack_params(...) (a list from .tolist() is faster from plain Python).
    Switching modes (stick, breakaway, end stops) is the caller's job: see integrator.
    """
    if held:
        dx3, dx4 = pressure_rates(x1, 0.0, x3, x4, open_a, open_b, p)
        return 0.0, 0.0, dx3, dx4
    dx3, dx4 = pressure_rates(x1, x2, x3, x4, open_a, open_b, p)
    return x2, sliding_acceleration(x1, x2, x3, x4, direction, p), dx3, dx4


def hold_excess(x1: float, x3: float, x4: float, at_stop: float, p) -> float:
    """How far the net force exceeds what holds the piston (> 0: it breaks away).

    Free stick: |F| - threshold. Against a stop s = +-1: the stop takes any outward
    force, so only the inward component counts: -s F - threshold.
    """
    force = pressure_force(x3, x4, p)
    threshold = breakaway_threshold(x1, p)
    if at_stop == 0.0:
        return abs(force) - threshold
    return -at_stop * force - threshold


def breakaway_direction(x3: float, x4: float, at_stop: float, p) -> float:
    """The direction a held piston starts moving in (erratum 7: sign of the net pressure force)."""
    if at_stop != 0.0:
        return -at_stop
    return 1.0 if pressure_force(x3, x4, p) >= 0.0 else -1.0
