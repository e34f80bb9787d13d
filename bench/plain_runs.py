"""Plain commands against the emulator, as the README says to type them (no chrt, no --set).

1. N fresh pairs: `rig emulate configs/emulator-udp.yaml &` then `rig run configs/emulator-udp.yaml`
   in a private network namespace over udp_multicast; each run compared with `rig simulate` of the
   same config with the same sensor models (max |position difference| at the run's cycle times).
2. N `rig run`s in a row against one emulator left running: each starts where the last ended
   (an approach move) after resetting the valve fault latched when the last rig went away.

Prints one row per run and the counts; the machine's noise (a shared VM) is in every figure.

    .venv/bin/python -m bench.plain_runs [--runs 10]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from logs.reader import read_run
from logs.record import LoopState
from rig.config import load_config
from rig.netns import network_namespace
from rig.simulate import simulate
from tests.system.rig_processes import UDP_CONFIG, run_rig, start_emulator, stop


def tracked(log: Path) -> tuple[np.ndarray, np.ndarray]:
    cycles = read_run(log).cycles
    tracking = cycles["state"] == int(LoopState.RUN)
    return cycles["t_s"][tracking], cycles["position_m"][tracking]


def simulated() -> tuple[np.ndarray, np.ndarray]:
    records = simulate(load_config(UDP_CONFIG, ["simulate.sensors=modelled"])).result.records
    return np.array([r.t_s for r in records]), np.array([r.position_m for r in records])


def row(i: int, result, log: Path, sim: tuple[np.ndarray, np.ndarray] | None) -> tuple[bool, str]:
    s = result.summary or {}
    ok = result.returncode == 0 and not s.get("trips")
    trip = "" if ok else (result.stderr.strip().splitlines() or ["?"])[-1][-60:]
    diff = approach = ""
    if log.exists() and s:
        t, x = tracked(log)
        if sim is not None and t.size:
            diff = f"{np.max(np.abs(x - np.interp(t, *sim))) * 1e3:.3f}"
        a = s.get("approach")
        approach = "none" if a is None else f"{a['from_m']:+.3f} -> {a['to_m']:+.3f} m, {a['duration_s']:.2f} s"
    err = s.get("max_abs_error_m")
    late = s.get("lateness_p99_s")
    return ok, (f"{i:4d} {'ok' if ok else 'TRIP':>5s} {diff:>11s} {err * 1e3 if err else float('nan'):8.2f} "
                f"{s.get('frames_lost', -1):6d} {late * 1e6 if late else float('nan'):8.0f}  {approach:32s} {trip}")


HEADER = f"{'run':>4s} {'end':>5s} {'vs sim mm':>11s} {'max|e| mm':>8s} {'lost':>6s} {'p99 us':>8s}  {'approach':32s}"


def fresh_pairs(runs: int, tmp: Path) -> None:
    sim = simulated()
    print(f"1. {runs} fresh pairs: plain `rig emulate` & + `rig run` (configs/emulator-udp.yaml)")
    print(HEADER)
    passed, within = 0, 0
    granted = ""
    with network_namespace("rigplain") as ns:
        for i in range(1, runs + 1):
            emulator = start_emulator(ns)
            try:
                log = tmp / f"fresh{i}.mcap"
                result = run_rig(ns, log, "--quiet")
            finally:
                stop(emulator)
            ok, text = row(i, result, log, sim)
            print(text)
            passed += ok
            if ok:
                t, x = tracked(log)
                within += bool(np.max(np.abs(x - np.interp(t, *sim))) < 2e-3)
                granted = result.summary["realtime"]["granted"]
    print(f"completed without a trip: {passed} of {runs}; within 2 mm of rig simulate: {within} of {runs}")
    print(f"real time granted to the loop: {granted}\n")


def in_a_row(runs: int, tmp: Path) -> None:
    print(f"2. {runs} plain `rig run`s in a row against one `rig emulate`")
    print(HEADER)
    passed = 0
    with network_namespace("rigrow") as ns:
        emulator = start_emulator(ns)
        try:
            for i in range(1, runs + 1):
                log = tmp / f"row{i}.mcap"
                result = run_rig(ns, log, "--quiet")
                ok, text = row(i, result, log, None)
                print(text)
                passed += ok
        finally:
            stop(emulator)
    print(f"completed without a trip: {passed} of {runs}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        fresh_pairs(args.runs, Path(tmp))
        in_a_row(args.runs, Path(tmp))


if __name__ == "__main__":
    main()
