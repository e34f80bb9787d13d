"""A tight reference solution of the hybrid plant: scipy LSODA with terminal events.

Independent of plant_emulator.integrator: the mode switching (stick, breakaway with
Coulomb in the force direction, inelastic end stops) is re-implemented here from the
paper's friction law and READING.md erratum 7. Only the smooth right-hand side in one
mode (plant_emulator.model.derivatives) and the valve's static maps are shared.
Spools with a lag are integrated as extra ODE states.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from plant_emulator.model import (
    PlantParams,
    PlantState,
    breakaway_threshold,
    derivatives,
    pack_params,
    pressure_force,
)
from plant_emulator.valve import flow_opening, spool_target


@dataclass
class Mode:
    held: bool
    direction: float
    at_stop: float


def _excess(x1: float, x3: float, x4: float, at_stop: float, p) -> float:
    force = pressure_force(x3, x4, p)
    threshold = breakaway_threshold(x1, p)
    return abs(force) - threshold if at_stop == 0.0 else -at_stop * force - threshold


def _settle(y: np.ndarray, at_stop: float, p) -> Mode:
    """Piston at rest: held if the force cannot move it, else sliding in the force direction."""
    y[1] = 0.0
    if _excess(y[0], y[2], y[3], at_stop, p) <= 0.0:
        return Mode(True, 0.0, at_stop)
    force = pressure_force(y[2], y[3], p)
    direction = -at_stop if at_stop != 0.0 else (1.0 if force >= 0.0 else -1.0)
    return Mode(False, direction, 0.0)


class ReferencePlant:
    """Sample-and-hold reference: advance(dt, setpoint) like plant_emulator.Plant."""

    def __init__(self, params: PlantParams, initial: PlantState, rtol: float = 1e-10) -> None:
        self.params = params
        self.p = pack_params(params).tolist()
        self.half = params.cylinder.half_stroke_m
        self.rtol = rtol
        count = params.valve_count
        spools = initial.spool_m or (0.0,) * count
        self.y = np.array([initial.x1, initial.x2, initial.x3, initial.x4,
                           spools[0], spools[1] if count == 2 else -spools[0]], dtype=float)
        self.t = 0.0
        self.events = 0
        at_stop = math.copysign(1.0, initial.x1) if abs(initial.x1) >= self.half and initial.x2 == 0.0 else 0.0
        if initial.x2 != 0.0:
            self.mode = Mode(False, math.copysign(1.0, initial.x2), 0.0)
        else:
            self.mode = _settle(self.y, at_stop, self.p)

    def _rhs(self, targets: tuple[float, float]) -> Callable:
        p, valves, five_port = self.p, self.params.valves, self.params.valve_count == 1
        mode = self.mode

        def rhs(_t: float, y: np.ndarray) -> list[float]:
            spool_rates = [0.0, 0.0]
            openings = [0.0, 0.0]
            for v in range(len(valves)):
                tau = valves[v].time_constant_s
                spool = y[4 + v] if tau > 0.0 else targets[v]
                spool_rates[v] = (targets[v] - y[4 + v]) / tau if tau > 0.0 else 0.0
                openings[v] = flow_opening(spool, valves[v].dead_band_m)
            if five_port:
                openings[1] = -openings[0]
                spool_rates[1] = -spool_rates[0]
            d = derivatives(y[0], 0.0 if mode.held else y[1], y[2], y[3], openings[0], openings[1],
                            mode.held, mode.direction, p)
            return [d[0], d[1], d[2], d[3], spool_rates[0], spool_rates[1]]

        return rhs

    def _events(self) -> list[Callable]:
        p, mode, half = self.p, self.mode, self.half
        if mode.held:
            def breakaway(_t, y):
                return _excess(y[0], y[2], y[3], mode.at_stop, p)
            breakaway.terminal, breakaway.direction = True, 1.0
            return [breakaway]

        def reversal(_t, y):
            return y[1] * mode.direction
        reversal.terminal, reversal.direction = True, -1.0

        def stop(_t, y):
            return mode.direction * y[0] - half
        stop.terminal, stop.direction = True, 1.0
        return [reversal, stop]

    def advance(self, dt_s: float, setpoint_m: tuple[float, ...]) -> None:
        c = self.params.cylinder
        valves = self.params.valves
        targets = [spool_target(setpoint_m[v], valves[v].null_offset_m, c.max_spool_m)
                   for v in range(len(valves))]
        if len(valves) == 1:
            targets.append(-targets[0])
        for v, valve in enumerate(valves):  # ideal valves sit on their target
            if valve.time_constant_s == 0.0:
                self.y[4 + v] = targets[v]
        if len(valves) == 1:
            self.y[5] = -self.y[4]
        t_end = self.t + dt_s
        while self.t < t_end - 1e-15:
            sol = solve_ivp(self._rhs(tuple(targets)), (self.t, t_end), self.y, method="LSODA",
                            rtol=self.rtol, atol=[1e-12, 1e-12, 1e-4, 1e-4, 1e-15, 1e-15],
                            events=self._events())
            if sol.status == -1:
                raise RuntimeError(sol.message)
            self.y = sol.y[:, -1].copy()
            self.t = sol.t[-1]
            if sol.status == 1:
                self._switch(sol)
            else:
                self.t = t_end

    def _switch(self, sol) -> None:
        self.events += 1
        if self.mode.held:
            force = pressure_force(self.y[2], self.y[3], self.p)
            at_stop = self.mode.at_stop
            direction = -at_stop if at_stop != 0.0 else (1.0 if force >= 0.0 else -1.0)
            self.mode = Mode(False, direction, 0.0)
            self.y[1] = 0.0
        elif len(sol.t_events[1]) > 0:
            self.y[0] = self.mode.direction * self.half
            self.mode = _settle(self.y, self.mode.direction, self.p)
        else:
            self.mode = _settle(self.y, 0.0, self.p)

    @property
    def state(self) -> PlantState:
        return PlantState(*(float(v) for v in self.y[:4]))
