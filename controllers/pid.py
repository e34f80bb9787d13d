"""A PVA baseline of the kind commercial positioners use.

u = Kp e + Ki int(e) + Kd e' + Kv theta2 + Ka theta3, e = theta1 - x1 (desired
minus measured, the usual PID sign), e' = theta2 - x2 from the estimated
velocity (no numerical derivative). Anti-windup: the integral is frozen while
the output saturates in the direction the error would push it, and its
contribution is clamped to +-integral_limit_m. Two 3-port valves get (u, -u).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ._common import saturate
from .types import Command, CylinderParams, Reference, State, ValveLayout


@dataclass(frozen=True, slots=True)
class PidParams:
    """Defaults: a coarse grid search on the paper's cosine, frictionless plant (19 mm peak error).

    Gains in spool metres per unit: kp [m/m], ki [m/(m s)], kd [m/(m/s)], kv [m/(m/s)], ka [m/(m/s^2)]."""

    kp: float = 0.006
    ki: float = 0.005
    kd: float = 1e-3
    kv: float = 4.5e-4
    ka: float = 0.0
    integral_limit_m: float = 3e-4

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "kv", "ka", "integral_limit_m"):
            value = getattr(self, name)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"PID gain {name} must be a finite number >= 0, got {value}")


class PvaController:
    """Position PID + velocity and acceleration feed-forward, output clamped to the spool limit."""

    def __init__(self, cylinder: CylinderParams, params: PidParams = PidParams()) -> None:
        self.layout: ValveLayout = cylinder.layout
        self.params = params
        self._umax = cylinder.max_spool_m
        self.reset()

    def reset(self) -> None:
        self._integral = 0.0  # Ki int(e) dt, in spool metres
        self._t_last: float | None = None
        self._last_output = 0.0
        self.requested_spool_m: tuple[float, ...] = (0.0,) * self.layout.valve_count

    def update(self, t: float, state: State, reference: Reference) -> Command:
        p = self.params
        error = reference.theta1 - state.x1
        if self._t_last is not None and t > self._t_last:
            saturated_same_way = abs(self._last_output) >= self._umax and error * self._last_output > 0.0
            if not saturated_same_way:
                limit = p.integral_limit_m
                self._integral = max(-limit, min(limit, self._integral + p.ki * error * (t - self._t_last)))
        self._t_last = t
        u = (p.kp * error + self._integral + p.kd * (reference.theta2 - state.x2)
             + p.kv * reference.theta2 + p.ka * reference.theta3)
        sent = saturate(u, self._umax)
        self._last_output = sent
        if self.layout is ValveLayout.FIVE_PORT:
            self.requested_spool_m = (u,)
            return Command((sent,))
        self.requested_spool_m = (u, -u)
        return Command((sent, -sent))
