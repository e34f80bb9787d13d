"""The emulated plant: state, sample-and-hold advance, valve fault hooks."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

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
# What loading numba's cached integrator costs a process here (importing numba and its target
# registries, loading the cache): bench/simulate.py's whole-process rows, numba minus python.
NUMBA_LOAD_S = 0.45
# numba's integrator per simulated second at 4 substeps per 1 ms, moving or at rest (~3 us a cycle).
NUMBA_COST_PER_SIM_S = 0.004
# Advances between two looks at the plain-Python integrator's cost (~0.1 s simulated at 1 kHz).
AUTO_WINDOW_ADVANCES = 128
_python_cost_paid_s = 0.0   # plain-Python integrator time this process has spent under "auto"


class RentOrBuy:
    """The "auto" kernel: the plain-Python integrator (no start-up) until its own measured cost says
    that loading numba's pays for the rest of the run, or for this process (a sweep of short runs).

    The plain-Python plant's cost per cycle is not one number: moving it is ~30 us, resting on stiction
    or in micro-reversals it is 10x that (every substep locates events). So the decision is made on the
    cost of the last window of advances, not on a prediction from the run's length. run_length_s None:
    the length is unknown, so numba at once (the emulator runs for as long as it is left running).
    """

    def __init__(self, run_length_s: float | None, cost_clock: Callable[[], float] = time.perf_counter) -> None:
        self.run_length_s = run_length_s
        self.cost_clock = cost_clock
        self._window_cost_s = 0.0
        self._window_sim_s = 0.0
        self._window_advances = 0

    def initial_kernel(self) -> str:
        if self.run_length_s is None or integrator.numba_loaded() or _python_cost_paid_s >= NUMBA_LOAD_S:
            return "numba"
        return "python"

    def record(self, cost_s: float, sim_s: float, t_s: float) -> bool:
        """One plain-Python advance of sim_s simulated seconds cost cost_s; True: switch to numba now."""
        global _python_cost_paid_s
        _python_cost_paid_s += cost_s
        self._window_cost_s += cost_s
        self._window_sim_s += sim_s
        self._window_advances += 1
        if self._window_advances < AUTO_WINDOW_ADVANCES:
            return False
        rate = self._window_cost_s / self._window_sim_s
        self._window_cost_s = self._window_sim_s = 0.0
        self._window_advances = 0
        remaining_s = max(0.0, (self.run_length_s or 0.0) - t_s)
        python_rest_s = rate * remaining_s
        numba_rest_s = NUMBA_LOAD_S + NUMBA_COST_PER_SIM_S * remaining_s
        return python_rest_s > numba_rest_s or _python_cost_paid_s >= NUMBA_LOAD_S


class Plant:
    """Eqs (1a)-(1d) with friction, end stops and valve dynamics, advanced in sample-and-hold intervals.

    substep_s: the largest RK4 substep; each advance(dt) takes ceil(dt / substep_s)
    equal substeps. kernel "numba" runs the compiled integrator (~2 us per 1 ms, after
    ~0.5 s of loading numba once per process), "python" the very same functions as plain
    Python over lists (~30 us per 1 ms moving, ~10x that at rest; no start-up), "auto" the plain
    Python one until its measured cost says numba pays for the rest of a run of run_length_s
    (RentOrBuy), then numba from the same state, exactly. use_numba=False is the older spelling
    of kernel="python".
    """

    def __init__(self, params: PlantParams, initial: PlantState,
                 substep_s: float = DEFAULT_SUBSTEP_S, use_numba: bool = True, kernel: str | None = None,
                 run_length_s: float | None = None, auto: RentOrBuy | None = None) -> None:
        if not (math.isfinite(substep_s) and substep_s > 0.0):
            raise ValueError(f"substep_s must be finite and > 0, got {substep_s!r}")
        kernel = kernel or ("numba" if use_numba else "python")
        if kernel not in KERNELS:
            raise ValueError(f"plant kernel must be one of {', '.join(KERNELS)}, got {kernel!r}")
        self._auto: RentOrBuy | None = None
        if kernel == "auto":
            policy = auto or RentOrBuy(run_length_s)
            kernel = policy.initial_kernel()
            self._auto = policy if kernel == "python" else None
        use_numba = kernel == "numba"
        self.params = params
        self._valve_count = params.valve_count   # asked on every advance and state
        self.kernel = kernel
        self.substep_s = float(substep_s)
        self._packed = pack_params(params)
        self._advance = integrator.advance_interval
        self._y = self._initial_vector(initial)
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
            self._use_numba()

    def _use_numba(self) -> None:
        """From here on the compiled integrator, on the very same state (list -> float64: exact)."""
        self._packed = np.array(self._packed, dtype=np.float64)
        self._y = np.array(self._y, dtype=np.float64)
        self._advance = integrator.compiled()
        self.kernel = "numba"
        self._auto = None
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
        auto = self._auto
        if auto is None:
            self._advance(self._y, self._packed, command_a, command_b, dt_s, self._last_substeps)
            self._t_s += dt_s
            return
        started = auto.cost_clock()
        self._advance(self._y, self._packed, command_a, command_b, dt_s, self._last_substeps)
        self._t_s += dt_s
        if auto.record(auto.cost_clock() - started, dt_s, self._t_s):
            self._use_numba()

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
