"""A 60-case matrix (plans/robustness.yaml) in --target sim: serial against Dask --workers N.

Runs the plan's cases the way `rig test` does (a log per case, no report), alternating
serial and parallel rounds so both see the same machine load, and prints per round and
as medians: wall time, the CPU time the cases got (this process's, or the workers' sum),
the speed-up, the load average, the cluster's start-up (separately: paid once per
`rig test`), and whether every case's figures are identical to the serial run's (the
timing figures excluded: compute time and overruns are wall-clock even in a simulation).
On a shared machine the wall-clock speed-up is bounded by the CPU share the scheduler
gives each of our processes; the CPU columns show how much that was.

    .venv/bin/python -m bench.sweep [--rounds 3] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from rig.testplan.engine import Parallelism, dask_client, judge_all, run_cases
from rig.testplan.plan import TIMING_FIGURES, expand, load_plan
from rig.testplan.targets import RunOptions

ROOT = Path(__file__).resolve().parents[1]
PLAN = ROOT / "plans" / "robustness.yaml"


def deterministic(results) -> list[tuple]:
    return [(r.name, r.trip, r.verdict.value, tuple(sorted((k, v) for k, v in r.summary.items()
                                                           if k not in TIMING_FIGURES + ("log",))))
            for r in results]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    cases = expand(load_plan(PLAN), PLAN)
    print(f"{len(cases)} cases of {PLAN.relative_to(ROOT)}, --target sim; {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f} at start")
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        options = RunOptions(target="sim", out_dir=tmp, trace=False)
        _warm()                                          # warm-up: imports and compiled kernels in this process
        run_cases(cases[:2], options)
        started = time.perf_counter()
        with dask_client(Parallelism(workers=args.workers)) as client:
            start_up = time.perf_counter() - started
            client.run(_warm)                            # the workers import and compile once, as above
            warm = time.perf_counter() - started - start_up
            serial_s, parallel_s, serial_cpu, parallel_cpu, same = [], [], [], [], []
            reference = None
            print(f"\nLocalCluster of {args.workers} workers: start {start_up:.1f} s, warm-up {warm:.1f} s")
            print(f"{'round':>5}  {'serial s':>9} {'cpu s':>6}  {'workers s':>9} {'cpu s':>6}  {'speed-up':>8}  "
                  f"{'load':>5}  same figures")
            for round_no in range(args.rounds):
                t0, c0 = time.perf_counter(), time.process_time()
                serial = run_cases(cases, options)
                t1, c1 = time.perf_counter(), time.process_time()
                parallel = judge_all(_on(client, cases, options), cases)
                t2 = time.perf_counter()
                serial_s.append(t1 - t0)
                parallel_s.append(t2 - t1)
                serial_cpu.append(c1 - c0)
                parallel_cpu.append(sum(r.cpu_s for r in parallel))
                reference = reference or deterministic(serial)
                identical = deterministic(serial) == reference == deterministic(parallel)
                same.append(identical)
                print(f"{round_no + 1:>5}  {t1 - t0:9.2f} {c1 - c0:6.2f}  {t2 - t1:9.2f} {parallel_cpu[-1]:6.2f}  "
                      f"{(t1 - t0) / (t2 - t1):8.2f}  {os.getloadavg()[0]:5.1f}  {'yes' if identical else 'NO'}")
    s, p = statistics.median(serial_s), statistics.median(parallel_s)
    sc, pc = statistics.median(serial_cpu), statistics.median(parallel_cpu)
    print(f"{'median':>5}  {s:9.2f} {sc:6.2f}  {p:9.2f} {pc:6.2f}  {s / p:8.2f}         {'yes' if all(same) else 'NO'}")
    print(f"\nCPU share we got: serial {sc / s:.0%} of one CPU, workers {pc / p:.0%} (of {args.workers} CPUs: "
          f"{pc / p / args.workers:.0%} each); with a whole CPU per process the speed-up would be "
          f"{sc / (pc / args.workers):.2f} (serial CPU time over the workers' CPU time per worker)")
    verdicts = [r.verdict.value for r in serial]
    print(f"\nverdicts: {verdicts.count('pass')} pass, {verdicts.count('fail')} fail (the envelope the plan maps)")


def _on(client, cases, options):
    from rig.testplan.engine import _run_on_dask

    return sorted(_run_on_dask(client, cases, options, lambda result, case: None), key=lambda r: r.index)


def _warm() -> None:
    from rig.config import load_config
    from rig.simulate import simulate

    # numba's integrator loaded now (rent-or-buy would load it some cases in): every case then runs it
    simulate(load_config(ROOT / "configs" / "paper.yaml", ["trajectory.duration_s=0.1", "simulate.plant_kernel=numba"]))


if __name__ == "__main__":
    main()
