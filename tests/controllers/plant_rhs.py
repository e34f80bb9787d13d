"""The frictionless cylinder of (1a)-(1d), written out for the tests only.

Independent of the laws' code: it uses nothing from controllers but its data types, and the
orifice flux of pneumatics.flow (the definition both sides share).
"""

from __future__ import annotations

import math

import numpy as np

from controllers.types import Command, CylinderParams, State, ValveLayout
from pneumatics.flow import chamber_flux


def valve_openings(cylinder: CylinderParams, command: Command) -> tuple[float, float]:
    """(u1, u2) of (1c)-(1d), saturated as a real valve would."""
    limit = cylinder.max_spool_m
    if cylinder.layout is ValveLayout.FIVE_PORT:
        u = max(-limit, min(limit, command.spool_m[0]))
        return u, -u
    return tuple(max(-limit, min(limit, u)) for u in command.spool_m)  # type: ignore[return-value]


def rhs(cylinder: CylinderParams, x: np.ndarray | list[float], u1: float, u2: float) -> list[float]:
    """x' for x = (x1, x2, Pa, Pb), no friction (Ks = Kc = 0)."""
    c = cylinder
    x1, x2, x3, x4 = (float(v) for v in x)
    sqrt_t = math.sqrt(c.temperature_k)
    fa = chamber_flux(x3, u1, c.supply_pa, c.exhaust_pa, sqrt_t, c.critical_ratio,
                      c.subsonic_coefficient, c.heat_ratio)
    fb = chamber_flux(x4, u2, c.supply_pa, c.exhaust_pa, sqrt_t, c.critical_ratio,
                      c.subsonic_coefficient, c.heat_ratio)
    la = c.half_stroke_m + x1 + c.dead_length_m
    lb = c.half_stroke_m - x1 + c.dead_length_m
    flow = c.gas_constant * c.temperature_k * c.discharge_coefficient * c.sonic_coefficient
    dx3 = -c.heat_ratio * (x3 * x2 - flow / c.area_a_m2 * c.port_width_a_m * fa * u1) / la
    dx4 = c.heat_ratio * (x4 * x2 + flow / c.area_b_m2 * c.port_width_b_m * fb * u2) / lb
    dx2 = (-c.viscous_nspm * x2 + c.area_a_m2 * x3 - c.area_b_m2 * x4) / c.mass_kg
    return [x2, dx2, dx3, dx4]


def closed_loop_rhs(cylinder, controller, trajectory, log=None):
    """Continuous control: the law is evaluated inside the integrator at every stage."""
    def f(t: float, x: np.ndarray) -> list[float]:
        command = controller.update(t, State(x[0], x[1], x[2], x[3]), trajectory.sample(t))
        if log is not None:
            log.append(command.requested_spool_m)
        return rhs(cylinder, x, *valve_openings(cylinder, command))
    return f


def simulate_sampled(cylinder, controller, trajectory, x0, t_end, period=1e-3, substeps=4, friction=None):
    """Sample-and-hold control at `period`, RK4 in between. Returns (t, x, commands)."""
    steps = int(round(t_end / period))
    x = np.array(x0, dtype=float)
    ts, xs, us = [], [], []
    h = period / substeps
    for n in range(steps + 1):
        t = n * period
        command = controller.update(t, State(x[0], x[1], x[2], x[3]), trajectory.sample(t))
        ts.append(t), xs.append(x.copy()), us.append(command)
        u1, u2 = valve_openings(cylinder, command)
        for _ in range(substeps):
            k1 = np.array(rhs(cylinder, x, u1, u2))
            k2 = np.array(rhs(cylinder, x + 0.5 * h * k1, u1, u2))
            k3 = np.array(rhs(cylinder, x + 0.5 * h * k2, u1, u2))
            k4 = np.array(rhs(cylinder, x + h * k3, u1, u2))
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(ts), np.array(xs), us
