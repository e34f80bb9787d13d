"""`rig simulate` speed and accuracy for each paper case (READING.md's table).

For every case: wall time of the loop (median of N runs after a warm-up), the
real-time factor, the max tracking error, and — for the cases without the
friction compensation — the max position difference against the same loop with
the plant replaced by a tight scipy LSODA reference (rtol 1e-10, hybrid modes by
events), so speed is never bought with accuracy.

    .venv/bin/python -m bench.simulate [--runs 7]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

import numpy as np

from rig import build
from rig.clock import SimulatedClock
from rig.config import load_config
from rig.sim_io import SimulatedRig
from rig.simulate import simulate
from tests.plant_emulator.plant_reference import ReferencePlant

CASES = [
    ("(16) no friction", [], True),
    ("(19) no friction", ["controller.name=eq19"], True),
    ("(24) K3=0", ["controller.name=eq24", "safety.braking_mps2=1000"], True),
    ("(16) Fc20 Fs30", ["plant.friction.coulomb_n=20", "plant.friction.static_n=30"], True),
    ("(16) Fs45", ["plant.friction.static_n=45"], True),
    ("(16) Fs45 + comp", ["plant.friction.static_n=45", "controller.friction_compensation=true"], False),
    ("(16) Fc20 Fs45", ["plant.friction.coulomb_n=20", "plant.friction.static_n=45"], True),
    ("(16) Fc20 Fs45 + comp", ["plant.friction.coulomb_n=20", "plant.friction.static_n=45",
                               "controller.friction_compensation=true"], False),
]


class _ReferenceAdapter(ReferencePlant):
    """The scipy reference behind the SimulatedRig's plant interface."""

    @property
    def supply_pa(self) -> float:
        return self.params.cylinder.supply_pa

    @property
    def acceleration_mps2(self) -> float:
        return float("nan")   # only used by the friction compensation, not compared here


def reference_positions(overrides: list[str]) -> np.ndarray:
    config = load_config(ROOT / "configs" / "paper.yaml", overrides)
    true = config.true_plant()
    plant = _ReferenceAdapter(build.plant_params(true), build.initial_state(true), rtol=1e-10)
    loop = build.rig_loop(config, SimulatedRig(plant), SimulatedClock())
    return np.array([r.true_position_m for r in loop.run().records])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--substep", type=float, default=None, help="override simulate.substep_s")
    args = parser.parse_args()
    extra = [f"simulate.substep_s={args.substep}"] if args.substep else []
    print(f"rig simulate, 1 kHz control, 2 s simulated, median of {args.runs} runs after a warm-up\n")
    header = (f"{'case':24s} {'wall ms':>8s} {'p90 ms':>7s} {'x real time':>11s} {'max err mm':>10s} "
              f"{'rms mm':>7s} {'vs LSODA um':>11s}")
    print(header)
    print("-" * len(header))
    for name, overrides, compare in CASES:
        config = load_config(ROOT / "configs" / "paper.yaml", overrides + extra)
        simulate(config)  # warm-up (numba cache load, imports)
        walls, summary, positions = [], None, None
        for _ in range(args.runs):
            outcome = simulate(config)
            walls.append(outcome.summary["wall_s"])
            summary = outcome.summary
            positions = np.array([r.true_position_m for r in outcome.result.records])
        wall = statistics.median(walls)
        p90 = float(np.percentile(walls, 90))
        diff = "n/a"
        if compare:
            reference = reference_positions(overrides)
            n = min(len(reference), len(positions))
            diff = f"{np.max(np.abs(reference[:n] - positions[:n])) * 1e6:.3f}"
        print(f"{name:24s} {wall * 1e3:8.1f} {p90 * 1e3:7.1f} {summary['simulated_s'] / wall:11.0f} "
              f"{summary['max_abs_error_m'] * 1e3:10.2f} {summary['rms_error_m'] * 1e3:7.2f} {diff:>11s}")


if __name__ == "__main__":
    main()
