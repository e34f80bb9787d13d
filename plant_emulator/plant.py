"""The emulated plant: state, sample-and-hold advance, valve fault hooks."""

from __future__ import annotations

import math

import numpy as np

from plant_emulator import integrator
from plant_emulator.integrator import (
    S_ACCEL,
    S_AT_STOP,
    S_DIRECTION,
    S_HELD,
    S_SPOOL_A,
    S_SPOOL_B,
    S_X1,
    S_X2,
    S_X3,
    S_X4,
    STATE_SIZE,
)
from plant_emulator.model import (
    I_VALVE,
    V_STUCK,
    V_STUCK_AT,
    VALVE_STRIDE,
    PlantParams,
    PlantState,
    breakaway_direction,
    hold_excess,
    pack_params,
    sliding_acceleration,
)

DEFAULT_SUBSTEP_S = 2.5e-4  # 4 substeps per 1 ms: bench/plant_step.py, < 1 um error at ~2 us per ms
_STOP_TOLERANCE_M = 1e-12

KERNELS = ("auto", "numba", "python")
# What loading numba's cached integrator costs here (~1 s: importing numba and its target registries)
# buys as many plain-Python substeps (~8 us each, lists instead of arrays): bench/simulate.py.
PYTHON_SUBSTEP_BUDGET = 100_000
_python_substeps_chosen = 0


def choose_kernel(kernel: str, expected_substeps: int) -> str:
    """The integrator for a run of about expected_substeps RK4 substeps: "numba" or "python".

    "auto" is rent-or-buy: plain Python (no start-up at all) until the substeps this process
    has run, or is about to run, in plain Python would have paid for loading numba; numba once
    it is loaded (a sweep keeps it) or the run is long. The emulator asks for numba itself: it
    runs for as long as it is left running, and its answer latency needs the 2 us step.
    """
    global _python_substeps_chosen
    if kernel not in KERNELS:
        raise ValueError(f"plant kernel must be one of {', '.join(KERNELS)}, got {kernel!r}")
    if kernel != "auto":
        return kernel
    if integrator.numba_loaded() or _python_substeps_chosen + expected_substeps > PYTHON_SUBSTEP_BUDGET:
        return "numba"
    _python_substeps_chosen += expected_substeps
    return "python"


class Plant:
    """Eqs (1a)-(1d) with friction, end stops and valve dynamics, advanced in sample-and-hold intervals.

    substep_s: the largest RK4 substep; each advance(dt) takes ceil(dt / substep_s)
    equal substeps. kernel "numba" runs the compiled integrator (~2 us per 1 ms, after
    ~1 s of loading numba once per process), "python" the very same functions as plain
    Python over lists (~30 us per 1 ms, no start-up): see choose_kernel.
    use_numba=False is the older spelling of kernel="python".
    """

    def __init__(self, params: PlantParams, initial: PlantState,
                 substep_s: float = DEFAULT_SUBSTEP_S, use_numba: bool = True, kernel: str | None = None) -> None:
        if not (math.isfinite(substep_s) and substep_s > 0.0):
            raise ValueError(f"substep_s must be finite and > 0, got {substep_s!r}")
        kernel = kernel or ("numba" if use_numba else "python")
        if kernel not in ("numba", "python"):
            raise ValueError(f"Plant kernel must be numba or python (auto: choose_kernel), got {kernel!r}")
        use_numba = kernel == "numba"
        self.params = params
        self._valve_count = params.valve_count   # asked on every advance and state
        self.kernel = kernel
        self.substep_s = float(substep_s)
        self._packed = pack_params(params)
        self._advance = integrator.compiled() if use_numba else integrator.advance_interval
        self._y = self._initial_vector(initial)
        if not use_numba:
            # Plain Python indexes lists of floats ~3x faster than numpy arrays (no scalar boxing).
            self._packed = self._packed.tolist()
            self._y = self._y.tolist()
        self._t_s = 0.0
        self._last_dt = -1.0
        self._last_substeps = 1
        for v, valve in enumerate(params.valves):
            if valve.stuck_at_m is not None:
                self.set_valve_stuck(v, valve.stuck_at_m)
        if use_numba:
            # Compile (or load numba's cache) now, on a scratch copy: a first advance in the loop
            # would hold the emulator for ~0.3 s before it answers its first SYNC.
            self._advance(self._y.copy(), self._packed, 0.0, 0.0, self.substep_s, 1)

    def _initial_vector(self, initial: PlantState) -> np.ndarray:
        p = self._packed
        half = self.params.cylinder.half_stroke_m
        values = (initial.x1, initial.x2, initial.x3, initial.x4, *initial.spool_m)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"initial state must be finite, got {initial}")
        if abs(initial.x1) > half + _STOP_TOLERANCE_M:
            raise ValueError(f"initial x1 = {initial.x1} m is outside the stroke +-{half} m")
        if initial.x3 <= 0.0 or initial.x4 <= 0.0:
            raise ValueError(f"initial pressures must be > 0 Pa (absolute), got {initial.x3}, {initial.x4}")
        count = self.params.valve_count
        spools = initial.spool_m or (0.0,) * count
        if len(spools) != count:
            raise ValueError(f"initial spool_m needs {count} value(s) for layout "
                             f"{self.params.cylinder.layout.value}, got {len(spools)}")
        y = np.zeros(STATE_SIZE)
        y[S_X1], y[S_X2], y[S_X3], y[S_X4] = min(max(initial.x1, -half), half), initial.x2, initial.x3, initial.x4
        y[S_SPOOL_A] = spools[0]
        y[S_SPOOL_B] = spools[1] if count == 2 else -spools[0]
        at_stop = 0.0
        if abs(y[S_X1]) >= half - _STOP_TOLERANCE_M and y[S_X1] * y[S_X2] >= 0.0:
            at_stop = math.copysign(1.0, y[S_X1])  # at a stop and not moving away from it
        if y[S_X2] != 0.0 and at_stop == 0.0:
            y[S_DIRECTION] = math.copysign(1.0, y[S_X2])
        else:
            y[S_X2] = 0.0
            y[S_AT_STOP] = at_stop
            y[S_HELD] = 1.0
            if hold_excess(y[S_X1], y[S_X3], y[S_X4], at_stop, p) > 0.0:
                y[S_HELD], y[S_AT_STOP] = 0.0, 0.0
                y[S_DIRECTION] = breakaway_direction(y[S_X3], y[S_X4], at_stop, p)
        if y[S_HELD] == 0.0:
            y[S_ACCEL] = sliding_acceleration(y[S_X1], y[S_X2], y[S_X3], y[S_X4], y[S_DIRECTION], p)
        return y

    def advance(self, dt_s: float, setpoint_m: tuple[float, ...]) -> None:
        """Integrate dt_s seconds with the valve setpoint(s) held (one per valve of the layout)."""
        if dt_s != self._last_dt:
            if not (math.isfinite(dt_s) and dt_s > 0.0):
                raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
            self._last_substeps = max(1, math.ceil(dt_s / self.substep_s - 1e-9))
            self._last_dt = dt_s
        if len(setpoint_m) != self._valve_count:
            raise ValueError(f"setpoint needs {self._valve_count} value(s), got {len(setpoint_m)}")
        command_a = float(setpoint_m[0])
        command_b = float(setpoint_m[1]) if len(setpoint_m) == 2 else 0.0
        if not (math.isfinite(command_a) and math.isfinite(command_b)):
            raise ValueError(f"setpoint must be finite, got {setpoint_m!r}")
        self._advance(self._y, self._packed, command_a, command_b, dt_s, self._last_substeps)
        self._t_s += dt_s

    @property
    def t_s(self) -> float:
        return self._t_s

    @property
    def state(self) -> PlantState:
        y = self._y
        # Plain floats in one call (numba's state is an array: indexing it boxes each element).
        x1, x2, x3, x4, spool_a, spool_b, held, _, at_stop, _ = y if isinstance(y, list) else y.tolist()
        return PlantState(x1=x1, x2=x2, x3=x3, x4=x4,
                          spool_m=(spool_a,) if self._valve_count == 1 else (spool_a, spool_b),
                          stuck=held != 0.0, at_stop=int(at_stop))

    @property
    def acceleration_mps2(self) -> float:
        """The true x2' at the end of the last interval (0 while held)."""
        return float(self._y[S_ACCEL])

    @property
    def supply_pa(self) -> float:
        return self.params.cylinder.supply_pa

    # --- fault hooks -------------------------------------------------------------------

    def set_valve_stuck(self, valve_index: int, at_m: float | None = None) -> None:
        """Freeze valve `valve_index`'s spool at at_m (None: where it is now)."""
        base = self._valve_base(valve_index)
        position = self._spool(valve_index) if at_m is None else float(at_m)
        if not math.isfinite(position):
            raise ValueError(f"stuck spool position must be finite, got {at_m!r}")
        self._packed[base + V_STUCK] = 1.0
        self._packed[base + V_STUCK_AT] = position
        self._set_spool(valve_index, position)

    def release_valve(self, valve_index: int) -> None:
        """Let a stuck spool follow its command again (from where it was frozen)."""
        self._packed[self._valve_base(valve_index) + V_STUCK] = 0.0

    def valve_stuck(self, valve_index: int) -> bool:
        return bool(self._packed[self._valve_base(valve_index) + V_STUCK] != 0.0)

    def _valve_base(self, valve_index: int) -> int:
        if valve_index not in range(self.params.valve_count):
            raise ValueError(f"valve index {valve_index} out of range for {self.params.valve_count} valve(s)")
        return I_VALVE + VALVE_STRIDE * valve_index

    def _spool(self, valve_index: int) -> float:
        return float(self._y[S_SPOOL_A if valve_index == 0 else S_SPOOL_B])

    def _set_spool(self, valve_index: int, position: float) -> None:
        if valve_index == 0:
            self._y[S_SPOOL_A] = position
            if self.params.valve_count == 1:
                self._y[S_SPOOL_B] = -position
        else:
            self._y[S_SPOOL_B] = position
