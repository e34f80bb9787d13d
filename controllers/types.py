"""The controllers' interface: State and Reference in, Command out, the Controller and Trajectory protocols.

CylinderParams and ValveLayout live in the shared `pneumatics` package (the physics uses them
too); they are re-exported here because every law takes them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from pneumatics.cylinder import CylinderParams, ValveLayout

__all__ = ["Command", "Controller", "CylinderParams", "Reference", "State", "Trajectory", "ValveLayout"]


@dataclass(slots=True)
class State:
    """The plant state as the controller sees it (estimated from the sensors).

    x1 position [m], x2 velocity [m/s], x3 = Pa, x4 = Pb [Pa absolute],
    a measured acceleration [m/s^2] (nan when no estimate exists), friction_n: a known
    force [N] opposing +x motion besides Kf x2 (an observer's lumped friction estimate; the
    linearising laws take it into the acceleration they feed back).
    """

    x1: float
    x2: float
    x3: float
    x4: float
    a: float = math.nan
    friction_n: float = 0.0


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
    correction: the multiplier (1 + kappa a_er e1 / x1max) applied to the law's output;
    requested_m: the law's output before saturation (None: nothing was clipped, it is spool_m).
    The loop logs the requested command next to the one sent, so saturation shows in the log.
    finished: the controller has what it came for (a commissioning motion): the loop ends the
    run after this cycle, as if the trajectory had ended.
    """

    spool_m: tuple[float, ...]
    breakaway: bool = False
    correction: float = 1.0
    requested_m: tuple[float, ...] | None = None
    finished: bool = False

    @property
    def requested_spool_m(self) -> tuple[float, ...]:
        """The unsaturated command (spool_m when the law clipped nothing)."""
        return self.spool_m if self.requested_m is None else self.requested_m


class Controller(Protocol):
    """What the loop needs of a controller; every law and wrapper satisfies it."""

    layout: ValveLayout

    def reset(self) -> None: ...

    def update(self, t: float, state: State, reference: Reference) -> Command: ...


class Trajectory(Protocol):
    """A reference trajectory with its derivatives; sample(t) holds the end value after duration_s."""

    duration_s: float

    def sample(self, t: float) -> Reference: ...
