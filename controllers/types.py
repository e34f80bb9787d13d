"""Small data types shared by every room (the only things others import from here)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol


class ValveLayout(StrEnum):
    """How the cylinder is driven: one 5-port valve (u2 = -u1) or two 3-port valves."""

    FIVE_PORT = "five_port"
    TWO_THREE_PORT = "two_three_port"

    @property
    def valve_count(self) -> int:
        return 1 if self is ValveLayout.FIVE_PORT else 2


@dataclass(frozen=True, slots=True)
class CylinderParams:
    """The cylinder, valve and air as a model knows them (SI units, absolute pressures).

    Chamber A is on the negative side: its volume is A_a (l/2 + x1 + dead_length).
    """

    mass_kg: float = 10.0
    area_a_m2: float = math.pi * 0.016**2
    area_b_m2: float = math.pi * 0.016**2
    stroke_m: float = 1.0
    dead_length_m: float = 0.10
    supply_pa: float = 6.0e5
    exhaust_pa: float = 1.0e5
    temperature_k: float = 293.0
    discharge_coefficient: float = 0.8
    heat_ratio: float = 1.4
    gas_constant: float = 287.0
    viscous_nspm: float = 15.0
    port_width_a_m: float = 8.0e-3
    port_width_b_m: float = 8.0e-3
    max_spool_m: float = 1.0e-3
    layout: ValveLayout = ValveLayout.FIVE_PORT
    # Derived flow constants, filled in __post_init__ so hot loops read plain floats.
    critical_ratio: float = field(init=False)
    subsonic_coefficient: float = field(init=False)
    sonic_coefficient: float = field(init=False)

    def __post_init__(self) -> None:
        k = self.heat_ratio
        object.__setattr__(self, "critical_ratio", (2.0 / (k + 1.0)) ** (k / (k - 1.0)))
        object.__setattr__(
            self, "subsonic_coefficient",
            math.sqrt(2.0 / (k - 1.0) * ((k + 1.0) / 2.0) ** ((k + 1.0) / (k - 1.0))),
        )
        object.__setattr__(
            self, "sonic_coefficient",
            math.sqrt(k / self.gas_constant * (2.0 / (k + 1.0)) ** ((k + 1.0) / (k - 1.0))),
        )

    @property
    def half_stroke_m(self) -> float:
        return 0.5 * self.stroke_m


@dataclass(slots=True)
class State:
    """The plant state as the controller sees it (estimated from the sensors).

    x1 position [m], x2 velocity [m/s], x3 = Pa, x4 = Pb [Pa absolute],
    a measured acceleration [m/s^2] (nan when no estimate exists).
    """

    x1: float
    x2: float
    x3: float
    x4: float
    a: float = math.nan


@dataclass(frozen=True, slots=True)
class Reference:
    """Desired position, velocity, acceleration and the input omega of (14)."""

    theta1: float
    theta2: float
    theta3: float
    omega: float


@dataclass(frozen=True, slots=True)
class Command:
    """Spool position setpoint(s) [m]: one for a 5-port valve, (A, B) for two 3-port valves.

    breakaway: the friction compensation holds the valve fully open (piston stuck);
    correction: the multiplier (1 + kappa a_er e1 / x1max) applied to the law's output.
    """

    spool_m: tuple[float, ...]
    breakaway: bool = False
    correction: float = 1.0


class Controller(Protocol):
    """What the loop needs of a controller; every law and wrapper satisfies it."""

    layout: ValveLayout

    def reset(self) -> None: ...

    def update(self, t: float, state: State, reference: Reference) -> Command: ...


class Trajectory(Protocol):
    """A reference trajectory with its derivatives; sample(t) holds the end value after duration_s."""

    duration_s: float

    def sample(self, t: float) -> Reference: ...
