"""A PVA baseline of the kind commercial servo-pneumatic positioners use: PID + state feedback.

    u = u_ff + kp e1 + ki int(e1) + kd e2 + kdd e3,   e = desired - measured
    u_ff = kv theta2 + ka theta3 + kw omega

e2 from the estimated velocity, e3 from the acceleration the pressures measure,
(Aa x3 - Ab x4 - Kf x2 - friction)/M (State.a where the pressures are missing):
pneumatic positioners feed the pressure difference back because it damps the
cylinder's air-spring resonance, which a position PID alone cannot (on the paper's
rig ~14 rad/s with 5 % damping: a PID tuned by hand there hunts by centimetres).

Gains: None means derived from the cylinder and the tracking poles, as an
identification-based positioner would. Linearised about the piston position
(re-derived every cycle: the air spring stiffens towards the ends),

    F' = Kq u - Kp x2,   Kq = k R Ts Cd C0 w f_mean Ps/sqrt(Ts) (1/La + 1/Lb)   (flow gain)
                         Kp = k (Aa x3 / La + Ab x4 / Lb)                       (air-spring stiffness)
    M x''' = F' - Kf x''  =>  x / u = Kq / (s (M s^2 + Kf s + Kp)),

and with the integrator the closed loop is fourth order; all four poles at -p
(p = PID_BANDWIDTH_RATIO x the fastest tracking pole: 30 rad/s on the paper's rig) give kp = 4 M p^3/Kq, ki = M p^4/Kq,
kd = (6 M p^2 - Kp)/Kq, kdd = (4 M p - Kf)/Kq, and the exact feed-forward of the
linear model u_ff = (M omega + Kp theta2)/Kq (kv = Kp/Kq, kw = M/Kq, ka = 0).

Anti-windup: the integral only grows while the sent command is not saturated in
the direction the error pushes, and its share is clamped to +-integral_limit_m.
Two 3-port valves get (u, -u).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ._common import saturate
from .params import check_params, param
from .types import Command, CylinderParams, Reference, State, ValveLayout

GAIN_NAMES = ("kp", "ki", "kd", "kdd", "kv", "ka", "kw")
PID_BANDWIDTH_RATIO = 2.0   # the PVA's poles vs the fastest tracking pole (by measurement, bench/control.py)


def pid_bandwidth(tracking_poles: tuple[complex | float, ...]) -> float:
    """The PVA's quadruple pole magnitude [rad/s] from the tracking poles of the configuration."""
    return PID_BANDWIDTH_RATIO * max(abs(complex(p)) for p in tracking_poles)


@dataclass(frozen=True, slots=True)
class PidParams:
    """Gains in spool metres per unit; None = derived from the cylinder and `bandwidth_rad_s`.

    kp [m/m], ki [m/(m s)], kd [m/(m/s)], kdd [m/(m/s^2)]; feed-forward kv [m/(m/s)],
    ka [m/(m/s^2)], kw [m/(m/s^3)] on omega. f_mean: the flow function's mean (as in (19)).
    """

    kp: float | None = param(None, ge=0.0, le=1e3, doc="m of spool per m of error")
    ki: float | None = param(None, ge=0.0, le=1e3)
    kd: float | None = param(None, ge=0.0, le=1e3, doc="velocity error")
    kdd: float | None = param(None, ge=0.0, le=1e3, doc="acceleration error (from the pressures)")
    kv: float | None = param(None, ge=0.0, le=1e3, doc="velocity feed-forward")
    ka: float | None = param(None, ge=0.0, le=1e3, doc="acceleration feed-forward")
    kw: float | None = param(None, ge=0.0, le=1e3, doc="feed-forward on omega (jerk + Kf/M acceleration)")
    integral_limit_m: float = param(3e-4, ge=0.0, le=0.05)
    # None: PID_BANDWIDTH_RATIO x the fastest tracking pole (the registry derives it from the poles)
    bandwidth_rad_s: float | None = param(None, gt=0.0, le=1e4)
    f_mean: float = 0.75

    def __post_init__(self) -> None:
        check_params(self)
        if not 0.0 < self.f_mean <= 1.0:
            raise ValueError(f"f_mean must be in (0, 1], got {self.f_mean}")

    @property
    def derived(self) -> bool:
        return any(getattr(self, name) is None for name in GAIN_NAMES)


class PvaController:
    """PID + velocity/acceleration state feedback + feed-forward, output clamped to the spool limit."""

    def __init__(self, cylinder: CylinderParams, params: PidParams) -> None:
        self.layout: ValveLayout = cylinder.layout
        self.params = params
        self._umax = cylinder.max_spool_m
        self._mass, self._kf = cylinder.mass_kg, cylinder.viscous_nspm
        self._aa, self._ab = cylinder.area_a_m2, cylinder.area_b_m2
        self._k = cylinder.heat_ratio
        self._half, self._dead = cylinder.half_stroke_m, cylinder.dead_length_m
        self._mid_pa = 0.5 * (cylinder.supply_pa + cylinder.exhaust_pa)
        width = 0.5 * (cylinder.port_width_a_m + cylinder.port_width_b_m)
        sqrt_t = math.sqrt(cylinder.temperature_k)
        # Kq / (1/La + 1/Lb): k R Ts x (mass flow per metre of spool)
        self._flow_gain = (cylinder.heat_ratio * cylinder.gas_constant * cylinder.temperature_k
                           * cylinder.discharge_coefficient * cylinder.sonic_coefficient * width
                           * params.f_mean * cylinder.supply_pa / sqrt_t)
        self._fixed = None if params.derived else tuple(getattr(params, n) for n in GAIN_NAMES)
        if params.bandwidth_rad_s is not None:
            self._bandwidth = params.bandwidth_rad_s
        elif params.derived:
            raise ValueError("bandwidth_rad_s: derived gains need a bandwidth (build_controller derives it "
                             "from the tracking poles)")
        else:
            self._bandwidth = math.nan   # every gain given: the bandwidth is not used
        self.reset()

    def reset(self) -> None:
        self._integral = 0.0  # ki int(e) dt, in spool metres
        self._t_last: float | None = None
        self._last_output = 0.0

    def gains(self, x1: float, x3: float = math.nan, x4: float = math.nan) -> tuple[float, ...]:
        """(kp, ki, kd, kdd, kv, ka, kw) at position x1 (given gains override the derived ones)."""
        if self._fixed is not None:
            return self._fixed
        p = self.params
        x = min(self._half, max(-self._half, x1 if x1 == x1 else 0.0))
        la, lb = self._half + x + self._dead, self._half - x + self._dead
        pa = x3 if x3 == x3 else self._mid_pa
        pb = x4 if x4 == x4 else self._mid_pa
        kq = self._flow_gain * (1.0 / la + 1.0 / lb)
        stiffness = self._k * (self._aa * pa / la + self._ab * pb / lb)
        m, w = self._mass, self._bandwidth
        derived = (4.0 * m * w**3 / kq, m * w**4 / kq, max(0.0, 6.0 * m * w * w - stiffness) / kq,
                   max(0.0, 4.0 * m * w - self._kf) / kq, stiffness / kq, 0.0, m / kq)
        return tuple(derived[i] if getattr(p, name) is None else getattr(p, name)
                     for i, name in enumerate(GAIN_NAMES))

    def update(self, t: float, state: State, reference: Reference) -> Command:
        p = self.params
        kp, ki, kd, kdd, kv, ka, kw = self.gains(state.x1, state.x3, state.x4)
        error = reference.theta1 - state.x1
        if self._t_last is not None and t > self._t_last:
            saturated_same_way = abs(self._last_output) >= self._umax and error * self._last_output > 0.0
            if not saturated_same_way:
                limit = p.integral_limit_m
                self._integral = max(-limit, min(limit, self._integral + ki * error * (t - self._t_last)))
        self._t_last = t
        u = (kp * error + self._integral + kd * (reference.theta2 - state.x2)
             + kv * reference.theta2 + ka * reference.theta3 + kw * reference.omega)
        if kdd:
            accel = self._acceleration(state)
            if accel == accel:
                u += kdd * (reference.theta3 - accel)
        if u != u:
            u = 0.0
        sent = saturate(u, self._umax)
        self._last_output = sent
        if self.layout is ValveLayout.FIVE_PORT:
            return Command((sent,), requested_m=(u,))
        return Command((sent, -sent), requested_m=(u, -u))

    def _acceleration(self, state: State) -> float:
        force = self._aa * state.x3 - self._ab * state.x4
        if force == force:
            return (force - self._kf * state.x2 - state.friction_n) / self._mass
        return state.a
