"""The cylinder and its valve(s) as every model of them knows them: parameters and chamber geometry."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum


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


def chamber_lengths(x1: float, half_stroke: float, dead_length: float) -> tuple[float, float]:
    """(l/2 + x1 + Delta, l/2 - x1 + Delta), with x1 clipped to the end stops so a bad
    position reading can never make a chamber volume vanish (division by zero)."""
    if x1 > half_stroke:
        x1 = half_stroke
    elif x1 < -half_stroke:
        x1 = -half_stroke
    return half_stroke + x1 + dead_length, half_stroke - x1 + dead_length
