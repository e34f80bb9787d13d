"""Plant integrator: substeps per 1 ms vs cost per advance(1 ms) vs accuracy against a tight reference.

Run: .venv/bin/python -m bench.plant_step [--quick]

Cases (all from the paper's initial state, 1 ms sample-and-hold, 2 s, Fs = 45 N, Fc = 20 N):
- open-loop: spool step then sine; sticks at the start, slides into the +l/2 stop, holds,
  leaves it, reverses (stick-slip) ;
- closed-loop: a PD on position tracking the paper's theta1 (the real laws live in controllers/);
- full-open: +-Xmax bang-bang into both stops and holding there (chamber pressure at Ps:
  where the orifice law's slope is unbounded).
The reference is scipy LSODA at rtol 1e-10 with terminal events (tests/plant_emulator/plant_reference.py).
"""

from __future__ import annotations

import math
import time

import numpy as np

from plant_emulator import (
    FrictionParams,
    Plant,
    PlantParams,
    integrator,
    paper_initial_state,
)
from tests.plant_emulator.plant_reference import ReferencePlant

DT = 1e-3
STEPS = 2000
SUBSTEPS = (1, 2, 4, 5, 10, 20)


def open_loop(t: float, _x1: float, _x2: float) -> float:
    return 0.6e-3 if t < 1.2 else -0.6e-3 * math.sin(2.0 * math.pi * 0.8 * (t - 1.2))


def closed_loop(t: float, x1: float, x2: float) -> float:
    theta = -0.5 * math.cos(0.5 * math.pi * t)
    theta_dot = 0.25 * math.pi * math.sin(0.5 * math.pi * t)
    return 0.03 * (theta - x1) + 0.003 * (theta_dot - x2)


def full_open(t: float, _x1: float, _x2: float) -> float:
    return 1e-3 if (t % 1.0) < 0.5 else -1e-3


CASES = {"open-loop": open_loop, "closed-loop": closed_loop, "full-open": full_open}


def run(plant, law) -> np.ndarray:
    """Trajectory of (x1, x3, x4) at every sample instant, the law fed with the plant's own state."""
    out = np.empty((STEPS, 3))
    for k in range(STEPS):
        s = plant.state
        plant.advance(DT, (law(k * DT, s.x1, s.x2),))
        s = plant.state
        out[k] = (s.x1, s.x3, s.x4)
    return out


def advance_cost_us(params: PlantParams, substeps: int) -> tuple[float, float]:
    """Median and p99 of one Plant.advance(1 ms) over the closed-loop case, controller excluded."""
    plant = Plant(params, paper_initial_state(), substep_s=DT / substeps)
    samples = np.empty(STEPS)
    for k in range(STEPS):
        s = plant.state
        u = closed_loop(k * DT, s.x1, s.x2)
        t0 = time.perf_counter_ns()
        plant.advance(DT, (u,))
        samples[k] = time.perf_counter_ns() - t0
    return float(np.median(samples)) / 1e3, float(np.percentile(samples, 99)) / 1e3


def main() -> None:
    params = PlantParams(friction=FrictionParams(static_n=45.0, coulomb_n=20.0))
    t0 = time.perf_counter()
    integrator.compiled()
    Plant(params, paper_initial_state()).advance(DT, (0.0,))
    print(f"numba first call (compile or cache load): {time.perf_counter() - t0:.2f} s")

    references = {}
    for name, law in CASES.items():
        t0 = time.perf_counter()
        references[name] = run(ReferencePlant(params, paper_initial_state()), law)
        print(f"reference {name}: {time.perf_counter() - t0:.1f} s wall")

    header = (f"{'substeps/ms':>11} {'median us':>10} {'p99 us':>8} "
              + " ".join(f"{n + ' mm':>15}" for n in CASES) + f" {'max dP kPa':>11} {'sim 2 s ms':>10}")
    print()
    print("cost per advance(1 ms); max |x1 - x1_ref| [mm]; max pressure error over all cases;")
    print("wall time of the whole 2 s closed-loop run (plant + PD law + state reads)")
    print(header)
    for n in SUBSTEPS:
        median, p99 = advance_cost_us(params, n)
        errors, dp = [], 0.0
        for name, law in CASES.items():
            traj = run(Plant(params, paper_initial_state(), substep_s=DT / n), law)
            errors.append(float(np.max(np.abs(traj[:, 0] - references[name][:, 0]))) * 1e3)
            dp = max(dp, float(np.max(np.abs(traj[:, 1:] - references[name][:, 1:]))) / 1e3)
        plant = Plant(params, paper_initial_state(), substep_s=DT / n)
        t0 = time.perf_counter()
        run(plant, closed_loop)
        wall_ms = (time.perf_counter() - t0) * 1e3
        print(f"{n:>11} {median:>10.2f} {p99:>8.2f} " + " ".join(f"{e:>15.2e}" for e in errors)
              + f" {dp:>11.3f} {wall_ms:>10.1f}")


if __name__ == "__main__":
    main()
