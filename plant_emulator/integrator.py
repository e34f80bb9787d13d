"""Fixed-step RK4 with event handling for stick-slip and end stops, compiled by numba.

One call integrates one sample-and-hold interval (the command is constant over it)
in n equal substeps. The hybrid modes are switched at substep level:

- sliding: the Coulomb sign is the mode's `direction` (never sign(x2), which would
  make RK4 chatter across v = 0). When a substep ends with the velocity reversed,
  or past an end stop, the event is located by regula falsi (Illinois) on re-run
  partial RK4 steps; the piston then sticks (|F| <= threshold), reverses with
  Coulomb in the force direction (erratum 7), or stops inelastically at +-l/2.
- held (static friction or an end stop): x1 frozen, x2 = 0, pressures integrate;
  breakaway is located the same way on hold_excess (a stop takes any outward force).

Every function here and in model/valve/friction/pneumatics.flow is plain
Python over `math`; compiled() recompiles the same code objects with numba
(cache=True). The cache name carries a hash of all those sources, because numba
alone does not notice a change in a callee's module.
"""

from __future__ import annotations

import hashlib
import inspect
import sys
import types
from collections.abc import Callable

from plant_emulator import friction, model, valve
from plant_emulator.friction import profile_value  # noqa: F401  (rebound when compiling)
from plant_emulator.model import (
    I_FIVE_PORT,
    I_HALF_STROKE,
    I_MAX_SPOOL,
    I_VALVE,
    V_BAND,
    V_OFFSET,
    V_STUCK,
    V_STUCK_AT,
    V_TAU,
    VALVE_STRIDE,
    breakaway_direction,
    derivatives,
    hold_excess,
    sliding_acceleration,
)
from plant_emulator.valve import flow_opening, spool_after, spool_target
from pneumatics import flow

# State vector layout of the compiled integrator.
S_X1, S_X2, S_X3, S_X4, S_SPOOL_A, S_SPOOL_B, S_HELD, S_DIRECTION, S_AT_STOP, S_ACCEL = range(10)
STATE_SIZE = 10

PRESSURE_FLOOR_PA = 1.0  # only reachable with absurdly coarse substeps; keeps the flow law defined
MAX_EVENTS_PER_SUBSTEP = 8
ROOT_ITERATIONS = 8
EVENT_HOLD, EVENT_REVERSAL, EVENT_STOP = 0, 1, 2


def valve_targets(command_a: float, command_b: float, p):
    """Spool targets of valves A and B for the held command (5-port: B mirrors A)."""
    max_spool = p[I_MAX_SPOOL]
    target_a = spool_target(command_a, p[I_VALVE + V_OFFSET], max_spool)
    if p[I_FIVE_PORT] != 0.0:
        return target_a, -target_a
    target_b = spool_target(command_b, p[I_VALVE + VALVE_STRIDE + V_OFFSET], max_spool)
    return target_a, target_b


def spool_position(spool: float, target: float, v: int, elapsed: float, p) -> float:
    """Spool of valve v after `elapsed` seconds; a stuck spool stays frozen."""
    base = I_VALVE + VALVE_STRIDE * v
    if p[base + V_STUCK] != 0.0:
        return p[base + V_STUCK_AT]
    return spool_after(spool, target, p[base + V_TAU], elapsed)


def openings_at(spool_a: float, spool_b: float, target_a: float, target_b: float, elapsed: float, p):
    """Flow openings (u1, u2) after `elapsed` seconds (5-port: u2 = -u1 of the single valve)."""
    opening_a = flow_opening(spool_position(spool_a, target_a, 0, elapsed, p), p[I_VALVE + V_BAND])
    if p[I_FIVE_PORT] != 0.0:
        return opening_a, -opening_a
    base_b = I_VALVE + VALVE_STRIDE
    opening_b = flow_opening(spool_position(spool_b, target_b, 1, elapsed, p), p[base_b + V_BAND])
    return opening_a, opening_b


def rk4_step(x1: float, x2: float, x3: float, x4: float, h: float, spool_a: float, spool_b: float,
             target_a: float, target_b: float, held: bool, direction: float, p):
    """One classical RK4 step of size h in a fixed friction mode."""
    oa0, ob0 = openings_at(spool_a, spool_b, target_a, target_b, 0.0, p)
    if spool_a == target_a and spool_b == target_b:
        # Spools at rest on their targets stay there (the lag is exact): one opening for the step.
        oam, obm, oa1, ob1 = oa0, ob0, oa0, ob0
    else:
        oam, obm = openings_at(spool_a, spool_b, target_a, target_b, 0.5 * h, p)
        oa1, ob1 = openings_at(spool_a, spool_b, target_a, target_b, h, p)
    half = 0.5 * h
    a1, b1, c1, d1 = derivatives(x1, x2, x3, x4, oa0, ob0, held, direction, p)
    a2, b2, c2, d2 = derivatives(x1 + half * a1, x2 + half * b1, x3 + half * c1, x4 + half * d1,
                                 oam, obm, held, direction, p)
    a3, b3, c3, d3 = derivatives(x1 + half * a2, x2 + half * b2, x3 + half * c2, x4 + half * d2,
                                 oam, obm, held, direction, p)
    a4, b4, c4, d4 = derivatives(x1 + h * a3, x2 + h * b3, x3 + h * c3, x4 + h * d3,
                                 oa1, ob1, held, direction, p)
    sixth = h / 6.0
    n1 = x1 + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    n2 = x2 + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
    n3 = max(x3 + sixth * (c1 + 2.0 * c2 + 2.0 * c3 + c4), PRESSURE_FLOOR_PA)
    n4 = max(x4 + sixth * (d1 + 2.0 * d2 + 2.0 * d3 + d4), PRESSURE_FLOOR_PA)
    return n1, n2, n3, n4


def event_value(kind: int, x1: float, x2: float, x3: float, x4: float, direction: float,
                at_stop: float, p) -> float:
    """Negative before the event, >= 0 once it has happened."""
    if kind == EVENT_HOLD:
        return hold_excess(x1, x3, x4, at_stop, p)
    if kind == EVENT_REVERSAL:
        return -x2 * direction
    return direction * x1 - p[I_HALF_STROKE]


def locate_event(kind: int, y, h: float, target_a: float, target_b: float, value_end: float, p) -> float:
    """Length of the partial step at whose end the event has just happened (Illinois regula falsi)."""
    x1, x2, x3, x4 = y[S_X1], y[S_X2], y[S_X3], y[S_X4]
    held = y[S_HELD] != 0.0
    direction, at_stop = y[S_DIRECTION], y[S_AT_STOP]
    lo, f_lo = 0.0, event_value(kind, x1, x2, x3, x4, direction, at_stop, p)
    hi, f_hi = h, value_end
    if f_lo >= 0.0:
        return 0.0
    side = 0
    for _ in range(ROOT_ITERATIONS):
        mid = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        if not (lo < mid < hi):
            mid = 0.5 * (lo + hi)
        n1, n2, n3, n4 = rk4_step(x1, x2, x3, x4, mid, y[S_SPOOL_A], y[S_SPOOL_B], target_a, target_b,
                                  held, direction, p)
        f_mid = event_value(kind, n1, n2, n3, n4, direction, at_stop, p)
        if f_mid >= 0.0:
            hi, f_hi = mid, f_mid
            if side == 1:
                f_lo *= 0.5
            side = 1
        else:
            lo, f_lo = mid, f_mid
            if side == -1:
                f_hi *= 0.5
            side = -1
    return hi


def commit_step(y, h: float, target_a: float, target_b: float, p) -> None:
    """Advance y by h in its current mode (spools by their exact lag)."""
    n1, n2, n3, n4 = rk4_step(y[S_X1], y[S_X2], y[S_X3], y[S_X4], h, y[S_SPOOL_A], y[S_SPOOL_B],
                              target_a, target_b, y[S_HELD] != 0.0, y[S_DIRECTION], p)
    store_step(y, n1, n2, n3, n4, h, target_a, target_b, p)


def store_step(y, n1: float, n2: float, n3: float, n4: float, h: float, target_a: float,
               target_b: float, p) -> None:
    """Write a computed step of length h into y and move the spools along their lag."""
    y[S_X1], y[S_X2], y[S_X3], y[S_X4] = n1, n2, n3, n4
    y[S_SPOOL_A] = spool_position(y[S_SPOOL_A], target_a, 0, h, p)
    if p[I_FIVE_PORT] != 0.0:
        y[S_SPOOL_B] = -y[S_SPOOL_A]
    else:
        y[S_SPOOL_B] = spool_position(y[S_SPOOL_B], target_b, 1, h, p)


def settle(y, at_stop: float, p) -> None:
    """Piston at rest (after a reversal or reaching a stop): hold it, or let it slide off."""
    y[S_X2] = 0.0
    y[S_AT_STOP] = at_stop
    if hold_excess(y[S_X1], y[S_X3], y[S_X4], at_stop, p) <= 0.0:
        y[S_HELD] = 1.0
    else:
        y[S_HELD] = 0.0
        y[S_DIRECTION] = breakaway_direction(y[S_X3], y[S_X4], at_stop, p)
        y[S_AT_STOP] = 0.0


def substep(y, h: float, target_a: float, target_b: float, p) -> None:
    """One substep with every mode switch inside it located and applied."""
    remaining = h
    half_stroke = p[I_HALF_STROKE]
    for _ in range(MAX_EVENTS_PER_SUBSTEP):
        held = y[S_HELD] != 0.0
        direction, at_stop = y[S_DIRECTION], y[S_AT_STOP]
        kind = -1
        value_end = 0.0
        n1, n2, n3, n4 = rk4_step(y[S_X1], y[S_X2], y[S_X3], y[S_X4], remaining, y[S_SPOOL_A],
                                  y[S_SPOOL_B], target_a, target_b, held, direction, p)
        if held:
            kind = EVENT_HOLD
            value_end = hold_excess(n1, n3, n4, at_stop, p)
        else:
            reversal = -n2 * direction
            past_stop = direction * n1 - half_stroke
            if reversal >= 0.0 or past_stop >= 0.0:
                # Whichever event a linear guess puts first; the other, if it also
                # happened, is caught when the rest of the substep is re-stepped.
                v0, x0 = -y[S_X2] * direction, direction * y[S_X1] - half_stroke
                t_rev = v0 / (v0 - reversal) if reversal >= 0.0 and reversal != v0 else 2.0
                t_stop = x0 / (x0 - past_stop) if past_stop >= 0.0 and past_stop != x0 else 2.0
                kind = EVENT_REVERSAL if t_rev <= t_stop else EVENT_STOP
                value_end = reversal if kind == EVENT_REVERSAL else past_stop
        if kind == -1 or (held and value_end <= 0.0):
            store_step(y, n1, n2, n3, n4, remaining, target_a, target_b, p)
            return
        partial = locate_event(kind, y, remaining, target_a, target_b, value_end, p)
        if partial > 0.0:
            commit_step(y, partial, target_a, target_b, p)
        remaining -= partial
        if kind == EVENT_HOLD:
            y[S_HELD] = 0.0
            y[S_DIRECTION] = breakaway_direction(y[S_X3], y[S_X4], at_stop, p)
            y[S_AT_STOP] = 0.0
            y[S_X2] = 0.0
        elif kind == EVENT_STOP:
            y[S_X1] = direction * half_stroke
            settle(y, direction, p)
        else:
            settle(y, 0.0, p)
        if remaining <= 0.0:
            return
    # Pathological event storm: finish the substep without switching, inside the stroke.
    commit_step(y, remaining, target_a, target_b, p)
    if y[S_X1] > half_stroke or y[S_X1] < -half_stroke:
        stop = 1.0 if y[S_X1] > 0.0 else -1.0
        y[S_X1] = stop * half_stroke
        settle(y, stop, p)


def advance_interval(y, p, command_a: float, command_b: float, dt: float, substeps: int) -> None:
    """Integrate y over dt with the command held, in `substeps` equal RK4 substeps."""
    target_a, target_b = valve_targets(command_a, command_b, p)
    h = dt / substeps
    for _ in range(substeps):
        substep(y, h, target_a, target_b, p)
    if y[S_HELD] != 0.0:
        y[S_ACCEL] = 0.0
    else:
        y[S_ACCEL] = sliding_acceleration(y[S_X1], y[S_X2], y[S_X3], y[S_X4], y[S_DIRECTION], p)


# --- numba compilation of the very functions above ---------------------------------

_COMPILE_ORDER: tuple[Callable, ...] = (
    flow.flow_ratio, flow.orifice_flux, flow.chamber_flux,
    valve.spool_target, valve.spool_after, valve.flow_opening,
    friction.profile_value,
    model.static_friction, model.coulomb_friction, model.breakaway_threshold, model.pressure_force,
    model.pressure_rates, model.sliding_acceleration, model.derivatives, model.hold_excess,
    model.breakaway_direction,
    valve_targets, spool_position, openings_at, rk4_step, event_value, locate_event, store_step,
    commit_step,
    settle, substep, advance_interval,
)

_compiled: dict[str, Callable] = {}


def _source_hash() -> str:
    digest = hashlib.sha1()
    for module in (flow, valve, friction, model, sys.modules[__name__]):
        digest.update(inspect.getsource(module).encode())
    return digest.hexdigest()[:10]


def numba_loaded() -> bool:
    """Whether compiled() has already paid numba's start-up in this process."""
    return "advance_interval" in _compiled


def compiled() -> Callable:
    """advance_interval compiled by numba (built and cached on first use)."""
    if "advance_interval" not in _compiled:
        from numba import njit

        suffix = _source_hash()
        for fn in _COMPILE_ORDER:
            scope = dict(fn.__globals__)
            scope.update(_compiled)
            # Cache files of every clone (pneumatics.flow's too) live next to this module;
            # the source hash in the name tracks changes to the callees' files.
            code = fn.__code__.replace(co_filename=__file__)
            clone = types.FunctionType(code, scope, fn.__name__, fn.__defaults__, fn.__closure__)
            clone.__qualname__ = f"{fn.__qualname__}_{suffix}"
            clone.__module__ = fn.__module__
            _compiled[fn.__name__] = njit(cache=True, error_model="numpy")(clone)
    return _compiled["advance_interval"]
