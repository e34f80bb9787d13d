"""Loop timing against the emulator: full loop vs a bare loop with the same wait, same run.

Makes a private network namespace and, inside it, alternates a bare loop (the WallClock's
sleep-then-spin wait and nothing else) with the full `rig run` loop against a
fresh `rig emulate` (udp_multicast; pinned to CPU 0, the loop to CPU 1), at 1 kHz
and 2 kHz, with SCHED_FIFO, pinning, mlockall and the GC frozen where granted.
Prints lateness median / p99 / p99.9 of both, their ratios, and compute time.

    .venv/bin/python bench/loop.py [--seconds 10] [--no-rt]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = os.path.dirname(os.path.realpath(__file__))
sys.path = [p for p in sys.path if os.path.realpath(p or ".") != HERE]
ROOT = Path(HERE).parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

CONFIG = ROOT / "configs" / "emulator-udp.yaml"


def bare_loop(period_s: float, seconds: float, spin_s: float) -> np.ndarray:
    from rig.clock import WallClock

    clock = WallClock(spin_s=spin_s)
    n = int(seconds / period_s)
    lateness = np.empty(n)
    start = clock.now() + period_s
    for k in range(n):
        deadline = start + k * period_s
        lateness[k] = clock.wait_until(deadline) - deadline
    return lateness


def full_loop(period_s: float, seconds: float, rt: bool) -> tuple[np.ndarray, np.ndarray, dict]:
    from rig.config import load_config
    from rig.run import run

    # The paper's cosine (starts where the piston rests, at -0.5 m), then hold its end.
    sets = [f"loop.period_s={period_s}", f"trajectory.hold_s={max(0.0, seconds - 2.0)}", "logging.enabled=true",
            "loop.sensor_wait_s=" + str(0.7 * period_s),
            f"safety.stale_cycles={round(0.01 / period_s)}"]   # the same 10 ms staleness limit at every rate
    if rt:
        sets += ["loop.realtime.sched_fifo=true", "loop.realtime.cpu=1", "loop.realtime.lock_memory=true",
                 "loop.realtime.gc=frozen"]
    config = load_config(CONFIG, sets + ["logging.directory=" + os.environ.get("BENCH_LOG_DIR", "/tmp")])
    # A fresh emulator per run: the piston rests at -0.5 m where the paper's cosine starts.
    prefix = ["chrt", "-f", "40", "taskset", "-c", "0"] if rt else []
    emulator = subprocess.Popen([*prefix, sys.executable, "-m", "rig.cli", "emulate", str(CONFIG),
                                 "--set", f"loop.period_s={period_s}"], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    emulator.stdout.readline()
    try:
        outcome = run(config, progress=False)
    finally:
        emulator.terminate()
        emulator.wait(10)
    records = outcome.result.records
    return (np.array([r.lateness_s for r in records]), np.array([r.compute_s for r in records]),
            outcome.summary | {"trip": outcome.trip})


def inner(seconds: float, rt: bool) -> None:
    from rig.clock import apply_realtime

    results = {}
    for hz in (1000, 2000):
        period = 1.0 / hz
        if rt:
            report = apply_realtime(True, 50, 1, True, "frozen")
            results.setdefault("notes", []).extend(report.notes)
        bare_runs, full_runs, compute_runs, trips = [], [], [], []
        for _ in range(2):   # alternate, so both see the same machine noise
            bare_runs.append(bare_loop(period, seconds / 2, 2.0e-4 if hz == 1000 else 1.5e-4))
            lateness, compute, summary = full_loop(period, seconds / 2, rt)
            full_runs.append(lateness)
            compute_runs.append(compute)
            trips.append(summary["trip"])
        results[hz] = {
            "bare": np.concatenate(bare_runs).tolist(), "full": np.concatenate(full_runs).tolist(),
            "compute": np.concatenate(compute_runs).tolist(), "trips": trips,
        }
    print(json.dumps(results))


def table(results: dict) -> None:
    def pct(a, q):
        return float(np.percentile(a, q)) * 1e6

    print("lateness (us) and compute (us); full = rig run vs emulator over udp_multicast, bare = same wait, no work")
    print(f"{'rate':>6s} {'loop':>5s} {'cycles':>7s} {'p50':>7s} {'p99':>7s} {'p99.9':>8s} {'max':>8s}")
    for hz in ("1000", "2000"):
        r = results[hz]
        bare, full, compute = np.array(r["bare"]), np.array(r["full"]), np.array(r["compute"])
        for name, a in (("bare", bare), ("full", full)):
            print(f"{hz:>6s} {name:>5s} {len(a):7d} {pct(a, 50):7.1f} {pct(a, 99):7.1f} {pct(a, 99.9):8.1f} {a.max() * 1e6:8.0f}")
        ratio = [pct(full, q) / max(pct(bare, q), 1e-3) for q in (50, 99, 99.9)]
        print(f"{hz:>6s} ratio full/bare: p50 {ratio[0]:.2f}  p99 {ratio[1]:.2f}  p99.9 {ratio[2]:.2f}")
        print(f"{hz:>6s} compute: p50 {pct(compute, 50):.1f}  p99 {pct(compute, 99):.1f}  max {compute.max() * 1e6:.0f}"
              f"   trips: {r['trips']}")
    if results.get("notes"):
        print("real-time options refused:", "; ".join(sorted(set(results["notes"]))))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="seconds per loop kind and rate")
    parser.add_argument("--no-rt", action="store_true", help="no SCHED_FIFO / pinning / mlockall")
    parser.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.inner:
        inner(args.seconds, not args.no_rt)
        return
    sys.path.insert(0, str(ROOT))
    from tests.system.netns import network_namespace

    with network_namespace("rigbench") as ns:
        argv = [sys.executable, str(Path(__file__).resolve()), "--inner", "--seconds", str(args.seconds)]
        argv += ["--no-rt"] if args.no_rt else []
        done = ns.run(argv, timeout=30 * args.seconds + 120, capture_output=True, text=True, cwd=ROOT)
        if done.returncode != 0:
            print(done.stderr)
            raise SystemExit(done.returncode)
        table(json.loads(done.stdout.strip().splitlines()[-1]))


if __name__ == "__main__":
    main()
