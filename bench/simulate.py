"""`rig simulate` speed and accuracy: the whole process, then each paper case in-process.

1. The whole process, as a user types it: `rig simulate configs/paper.yaml` (2 s simulated,
   writing its MCAP log), N times: wall time (median, min), CPU time, real-time factor; with the
   plant kernels auto (plain Python until its measured cost says numba pays), python and numba, for
   trajectory.hold_s 0, 8 and 18 (the piston at rest costs the plain-Python integrator ~10x its
   moving cost), and auto's ratio to the faster of the two.
2. Each paper case (READING.md's table) in-process, warm: wall time of the loop (median of N
   runs after a warm-up) with the numba and the plain-Python plant, the real-time factor, the
   max tracking error, and (cases without the friction compensation) the max position
   difference against the same loop with a tight scipy LSODA plant (rtol 1e-10, hybrid modes
   by events), so speed is never bought with accuracy.

    .venv/bin/python -m bench.simulate [--runs 7] [--process-runs 7]
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

import numpy as np

from bench.stages import stage_timer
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


def whole_process(runs: int, extra: list[str]) -> tuple[list[float], list[float]]:
    """Wall and CPU (user + system) seconds of `rig simulate configs/paper.yaml` as a fresh process."""
    walls, cpus = [], []
    # As a user runs it: Python may cache the bytecode it compiles (a shell with
    # PYTHONDONTWRITEBYTECODE set would pay compiling every module of ours on every run).
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    with tempfile.TemporaryDirectory() as logs:
        argv = [sys.executable, "-m", "rig.cli", "simulate", str(ROOT / "configs" / "paper.yaml"),
                "--set", f"logging.directory={logs}", *extra]
        for _ in range(runs):
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            started = time.perf_counter()
            done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=120, env=env)
            walls.append(time.perf_counter() - started)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
            if done.returncode != 0:
                raise SystemExit(f"rig simulate failed: {done.stderr.strip()}")
    return walls, cpus


KERNELS = ("auto", "python", "numba")
HOLDS_S = (0.0, 8.0, 18.0)


def process_table(runs: int) -> None:
    """Whole-process time per trajectory.hold_s and plant kernel, interleaved run by run (the machine's
    drift hits every kernel alike); auto's ratio to the faster of python and numba per row."""
    print(f"whole process: `rig simulate configs/paper.yaml --set trajectory.hold_s=H` (log written), "
          f"median of {runs} runs each, kernels interleaved\n")
    header = (f"{'hold_s':>6s} {'sim s':>6s} " + " ".join(f"{k + ' p50 s':>13s}" for k in KERNELS)
              + f" {'auto / faster':>13s} {'auto x real':>11s}")
    print(header)
    print("-" * len(header))
    for hold in HOLDS_S:
        walls: dict[str, list[float]] = {k: [] for k in KERNELS}
        for kernel in KERNELS:               # page cache and numba's cache warm, as for a user's second run
            whole_process(1, ["--set", f"simulate.plant_kernel={kernel}", "--set", f"trajectory.hold_s={hold}"])
        for _ in range(runs):
            for kernel in KERNELS:
                extra = ["--set", f"simulate.plant_kernel={kernel}", "--set", f"trajectory.hold_s={hold}"]
                walls[kernel].extend(whole_process(1, extra)[0])
        p50 = {k: statistics.median(v) for k, v in walls.items()}
        simulated = 2.0 + hold
        ratio = p50["auto"] / min(p50["python"], p50["numba"])
        print(f"{hold:6.0f} {simulated:6.0f} " + " ".join(f"{p50[k]:13.3f}" for k in KERNELS)
              + f" {ratio:13.2f} {simulated / p50['auto']:11.1f}")
    print()


def timed_runs(config, runs: int) -> tuple[list[float], object]:
    walls, outcome = [], None
    for _ in range(runs):
        outcome = simulate(config)
        walls.append(outcome.summary["wall_s"])
    return walls, outcome


def stage_table(runs: int) -> None:
    """Where each microsecond of a warm simulated cycle goes (numba plant, the paper's case).

    Every stage is wrapped in a perf_counter pair on one more run (~0.2 us each, so the stage
    sum runs a little over the plain run); "the rest" is the loop's own code: the clock, the
    cycle bookkeeping, the record's fields, keeping the record."""
    config = load_config(ROOT / "configs" / "paper.yaml", ["simulate.plant_kernel=numba"])
    simulate(config)
    plain = statistics.median(timed_runs(config, runs)[0])
    stages: dict[str, list[float]] = {}
    perf = time.perf_counter

    def timer(name: str, fn):
        return stage_timer(stages, name, fn)

    loop = build.rig_loop(config, build.simulated_rig(config), SimulatedClock())
    io = loop.io
    io.trigger = timer("trigger: plant advance (numba, 4 RK4 substeps)", io.trigger)
    io.collect = timer("collect: plant state -> Sample", io.collect)
    io.send, io.fault = timer("send", io.send), timer("io.fault", io.fault)
    loop.estimation.estimate = timer("estimate (truth)", loop.estimation.estimate)
    loop.trajectory.sample = timer("trajectory.sample", loop.trajectory.sample)
    loop.controller.update = timer("controller.update (16)", loop.controller.update)
    loop.safety.check = timer("safety.check", loop.safety.check)
    loop.safety.clamp = timer("safety.clamp", loop.safety.clamp)
    started = perf()
    result = loop.run()
    timed_wall = perf() - started
    cycles = len(result.records)
    print(f"\nwhere a warm simulated cycle goes ({cycles} cycles; plain run {plain / cycles * 1e6:.1f} us a cycle, "
          f"x{2.0 / plain:.0f} real time; timed run {timed_wall / cycles * 1e6:.1f} us)\n")
    print(f"{'stage':48s} {'mean us':>8s} {'share':>6s}")
    accounted = 0.0
    for name, samples in sorted(stages.items(), key=lambda kv: -sum(kv[1])):
        mean = sum(samples[-cycles:]) / cycles   # tracking cycles (the trajectory check samples before)
        accounted += mean
        print(f"{name:48s} {mean * 1e6:8.2f} {mean / (timed_wall / cycles) * 100:5.0f}%")
    rest = timed_wall / cycles - accounted
    print(f"{'the rest: loop, clock, record, bookkeeping':48s} {rest * 1e6:8.2f} {rest / (timed_wall / cycles) * 100:5.0f}%")
    print(f"{'100x real time would need':48s} {1e-3 / 100 * 1e6:8.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--process-runs", type=int, default=7)
    parser.add_argument("--substep", type=float, default=None, help="override simulate.substep_s")
    parser.add_argument("--no-stages", action="store_true", help="skip the table of where a cycle goes")
    args = parser.parse_args()
    if args.process_runs:
        process_table(args.process_runs)
    extra = [f"simulate.substep_s={args.substep}"] if args.substep else []
    print(f"in-process, warm: rig simulate, 1 kHz control, 2 s simulated, median of {args.runs} runs after a warm-up\n")
    header = (f"{'case':24s} {'numba ms':>8s} {'p90 ms':>7s} {'x real time':>11s} {'python ms':>9s} "
              f"{'max err mm':>10s} {'rms mm':>7s} {'vs LSODA um':>11s}")
    print(header)
    print("-" * len(header))
    for name, overrides, compare in CASES:
        config = load_config(ROOT / "configs" / "paper.yaml", overrides + extra + ["simulate.plant_kernel=numba"])
        simulate(config)  # warm-up (numba cache load, imports)
        walls, outcome = timed_runs(config, args.runs)
        summary = outcome.summary
        positions = np.array([r.true_position_m for r in outcome.result.records])
        python = load_config(ROOT / "configs" / "paper.yaml", overrides + extra + ["simulate.plant_kernel=python"])
        python_walls, python_outcome = timed_runs(python, max(1, args.runs // 2))
        python_positions = np.array([r.true_position_m for r in python_outcome.result.records])
        assert np.max(np.abs(python_positions - positions)) < 1e-9, "the two kernels must agree"
        wall = statistics.median(walls)
        p90 = float(np.percentile(walls, 90))
        diff = "n/a"
        if compare:
            reference = reference_positions(overrides)
            n = min(len(reference), len(positions))
            diff = f"{np.max(np.abs(reference[:n] - positions[:n])) * 1e6:.3f}"
        print(f"{name:24s} {wall * 1e3:8.1f} {p90 * 1e3:7.1f} {summary['simulated_s'] / wall:11.0f} "
              f"{statistics.median(python_walls) * 1e3:9.1f} "
              f"{summary['max_abs_error_m'] * 1e3:10.2f} {summary['rms_error_m'] * 1e3:7.2f} {diff:>11s}")
    if not args.no_stages:
        stage_table(args.runs)


if __name__ == "__main__":
    main()
