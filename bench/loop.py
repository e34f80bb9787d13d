"""Loop timing against the emulator: full loop vs a bare loop with the same wait, same run.

Makes a private network namespace and, inside it, alternates a bare loop (the WallClock's
sleep-then-spin wait and nothing else) with the full `rig run` loop against a
fresh `rig emulate` (udp_multicast), at 1 kHz and 2 kHz (and 2 kHz with a shorter sensor
wait). Both processes run as plain commands would: real time by default (loop.realtime:
SCHED_FIFO, the emulator on the first CPU and the loop on the last, locked memory, gc frozen);
the bare loop claims the same options. Prints lateness median / p99 / p99.9 of both, their
ratios, compute time, and at 1 kHz where each microsecond of a cycle's compute goes (one more
run with every stage timed: the loop's own code is not changed for it).

    .venv/bin/python -m bench.loop [--seconds 12] [--pairs 6] [--no-rt]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

import numpy as np

from bench.stages import stage_timer

CONFIG = ROOT / "configs" / "emulator-udp.yaml"


def bare_loop(period_s: float, seconds: float, spin_s: float) -> tuple[list[float], int]:
    """The full loop's wait and its skip rule (a wake-up a period late runs the current slot), no work."""
    from rig.clock import WallClock
    from rig.loop import slots_missed

    clock = WallClock(spin_s=spin_s)
    n = int(seconds / period_s)
    lateness, skipped = [], 0
    start = clock.now() + period_s
    k = 0
    while k < n:
        deadline = start + k * period_s
        missed, late = slots_missed(clock.wait_until(deadline), deadline, period_s)
        skipped += missed
        k += missed + 1
        lateness.append(late)
    return lateness, skipped


def timing_sets(period_s: float, wait_fraction: float, rt: bool) -> list[str]:
    """What both processes get: the rate, the sensor wait, real time on (the default) or off."""
    sets = [f"loop.period_s={period_s}", f"loop.sensor_wait_s={wait_fraction * period_s}"]
    return sets + ([] if rt else ["loop.realtime.enabled=false"])


def full_loop(period_s: float, seconds: float, wait_fraction: float, rt: bool, stages: dict | None = None) -> dict:
    from rig.config import load_config
    from rig.run import run

    # The paper's cosine (starts where the piston rests, at -0.5 m), then hold its end. The staleness
    # limit is configs/emulator-udp.yaml's 50 ms: a VM stall of ~10 ms must not end the measurement.
    timing = timing_sets(period_s, wait_fraction, rt)
    sets = timing + [f"trajectory.hold_s={max(0.0, seconds - 2.0)}", "logging.enabled=true",
                     f"safety.stale_cycles={round(0.05 / period_s)}"]
    config = load_config(CONFIG, sets + ["logging.directory=" + os.environ.get("BENCH_LOG_DIR", "/tmp")])
    # A fresh emulator per run: the piston rests at -0.5 m where the paper's cosine starts.
    emulator = subprocess.Popen([sys.executable, "-m", "rig.cli", "emulate", str(CONFIG),
                                 *(arg for item in timing for arg in ("--set", item))], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    emulator.stdout.readline()
    try:
        if stages is None:
            outcome = run(config, progress=False)
        else:
            with timed_stages(stages):
                outcome = run(config, progress=False)
    finally:
        emulator.terminate()
        emulator.wait(10)
    records = outcome.result.records
    column = lambda name: [getattr(r, name) for r in records]  # noqa: E731
    return {"lateness": column("lateness_s"), "compute": column("compute_s"), "io_out": column("io_out_s"),
            "received": sum(column("frames_received")), "missing": sum(column("frames_missing")),
            "skipped": outcome.summary["slots_skipped"], "trip": outcome.trip}


# (rate [Hz], sensor wait as a fraction of the period): the two rates, and at 2 kHz a shorter
# wait, which trades lateness for frames the emulator answers too late.
VARIANTS = ((1000, 0.7), (2000, 0.7), (2000, 0.5))


@contextmanager
def timed_stages(stages: dict[str, list[float]]):
    """Wrap every stage of the loop that rig.run builds in a timer (perf_counter pairs, ~0.1 us each)."""
    from rig import build

    original = build.rig_loop

    def timer(name: str, fn):
        return stage_timer(stages, name, fn)

    def rig_loop(*args, **kwargs):
        loop = original(*args, **kwargs)
        io = loop.io
        io.trigger = timer("trigger: heartbeat + SYNC send", io.trigger)
        io.send = timer("send: valve setpoint", io.send)
        io.fault = timer("io.fault: EMCY, heartbeats, status", io.fault)
        loop.estimation.estimate = timer("estimate: observer", loop.estimation.estimate)
        loop.controller.update = timer("controller.update", loop.controller.update)
        loop.safety.check = timer("safety.check", loop.safety.check)
        loop.safety.clamp = timer("safety.clamp", loop.safety.clamp)
        for sink in loop.sinks:
            sink.write_cycle = timer(f"sink {type(sink).__name__}.write_cycle", sink.write_cycle)
        trajectory = loop.trajectory
        trajectory.sample = timer("trajectory.sample", trajectory.sample)
        return loop

    build.rig_loop = rig_loop
    try:
        yield
    finally:
        build.rig_loop = original


def inner(seconds: float, pairs: int, rt: bool) -> None:
    from rig.clock import apply_realtime, realtime_request, release_realtime
    from rig.config import load_config

    results = {"variants": [], "notes": [], "granted": ""}
    for hz, wait_fraction in VARIANTS:
        period = 1.0 / hz
        bare, full = [], []
        for _ in range(pairs):   # alternate, so both see the same machine noise
            options = load_config(CONFIG, timing_sets(period, wait_fraction, rt)).loop.realtime
            granted = apply_realtime(realtime_request(options, "loop"))   # what `rig run` claims
            results["notes"] += granted.notes
            results["granted"] = granted.granted()
            try:
                lateness, skipped = bare_loop(period, seconds / pairs, options.spin_s)
            finally:
                release_realtime(granted)
            bare.append({"lateness": lateness, "skipped": skipped})
            full.append(full_loop(period, seconds / pairs, wait_fraction, rt))
        variant = {"hz": hz, "wait": wait_fraction, "bare": bare, "full": full}
        if hz == 1000:
            stages: dict[str, list[float]] = {}
            variant["profiled"] = full_loop(period, seconds / pairs, wait_fraction, rt, stages)
            variant["stages"] = stages
        results["variants"].append(variant)
    print(json.dumps(results))


def _pct(a, q) -> float:
    return float(np.percentile(a, q)) * 1e6


def table(results: dict) -> None:
    pairs = len(results["variants"][0]["bare"])
    print(f"lateness [us]: full = `rig run` against `rig emulate` over udp_multicast in a private netns, "
          f"bare = the same wait doing nothing; {pairs} alternating pairs per row")
    print("(a wake-up a period late or more skips to the current slot in both loops: 'skipped' counts those slots)")
    print(f"{'rate':>6s} {'wait':>5s} {'loop':>5s} {'cycles':>7s} {'p50':>7s} {'p99':>7s} {'p99.9':>8s} {'max':>8s} {'skipped':>8s}")
    for v in results["variants"]:
        hz, wait = v["hz"], v["wait"]
        bare_runs = v["bare"]
        bare = np.concatenate([np.array(b["lateness"]) for b in bare_runs])
        full_runs = v["full"]
        full = np.concatenate([np.array(f["lateness"]) for f in full_runs])
        for name, a, runs in (("bare", bare, bare_runs), ("full", full, full_runs)):
            print(f"{hz:6d} {wait:5.2f} {name:>5s} {len(a):7d} {_pct(a, 50):7.1f} {_pct(a, 99):7.1f} "
                  f"{_pct(a, 99.9):8.1f} {a.max() * 1e6:8.0f} {sum(r['skipped'] for r in runs):8d}")
        ratio = [_pct(full, q) / max(_pct(bare, q), 1e-3) for q in (50, 99, 99.9)]
        per_pair = [(_pct(b["lateness"], 99), _pct(f["lateness"], 99)) for b, f in zip(bare_runs, full_runs, strict=True)]
        ratios = [f / max(b, 1e-3) for b, f in per_pair]
        print(f"{'':13s} ratio full/bare: p50 {ratio[0]:.2f}  p99 {ratio[1]:.2f}  p99.9 {ratio[2]:.2f}   "
              f"p99 ratio, median of pairs: {np.median(ratios):.2f}")
        print(f"{'':13s} p99 per pair, bare/full: " + "  ".join(f"{b:.1f}/{f:.1f}" for b, f in per_pair))
        compute = np.concatenate([np.array(f["compute"]) for f in full_runs])
        io_out = np.concatenate([np.array(f["io_out"]) for f in full_runs])
        print(f"{'':13s} compute p50/p99: total {_pct(compute, 50):.1f}/{_pct(compute, 99):.1f}  "
              f"sending I/O {_pct(io_out, 50):.1f}/{_pct(io_out, 99):.1f}  "
              f"the rest {_pct(compute - io_out, 50):.1f}/{_pct(compute - io_out, 99):.1f}")
        received = sum(f["received"] for f in full_runs)
        missing = sum(f["missing"] for f in full_runs)
        trips = [f["trip"] for f in full_runs if f["trip"]]
        print(f"{'':13s} frames answered too late: {100 * missing / max(1, received + missing):.2f} %   "
              f"trips: {trips or 'none'}")
        if "stages" in v:
            stage_table(v["profiled"], v["stages"])
    print(f"real time granted to the loop (bare and full alike): {results['granted']}")
    if results["notes"]:
        print("real-time options refused:", "; ".join(sorted(set(results["notes"]))))


def stage_table(profiled: dict, stages: dict[str, list[float]]) -> None:
    """Where each microsecond of a cycle goes: each stage's own time over the tracking cycles."""
    cycles = len(profiled["compute"])
    compute = np.array(profiled["compute"])
    print(f"{'':13s} where a cycle's compute goes, 1 kHz, one more run with every stage timed ({cycles} cycles, us):")
    print(f"{'':15s}{'stage':44s} {'p50':>7s} {'p99':>7s} {'mean':>7s}")
    inside, after = 0.0, []
    for name, samples in sorted(stages.items(), key=lambda kv: -float(np.mean(kv[1][-cycles:]))):
        tracking = np.array(samples[-cycles:])       # the last calls: one per tracking cycle (arming came first)
        if name.startswith("sink"):
            after.append((name, tracking))
            continue
        inside += float(np.mean(tracking))
        print(f"{'':15s}{name:44s} {_pct(tracking, 50):7.1f} {_pct(tracking, 99):7.1f} {np.mean(tracking) * 1e6:7.1f}")
    rest = float(np.mean(compute)) - inside
    print(f"{'':15s}{'the rest (record, bookkeeping, the timers)':44s} {'':7s} {'':7s} {rest * 1e6:7.1f}")
    print(f"{'':15s}{'= compute (the cycle minus its sensor wait)':44s} {_pct(compute, 50):7.1f} "
          f"{_pct(compute, 99):7.1f} {float(np.mean(compute)) * 1e6:7.1f}")
    for name, tracking in after:
        print(f"{'':15s}{name + ' (after compute)':44s} {_pct(tracking, 50):7.1f} {_pct(tracking, 99):7.1f} "
              f"{np.mean(tracking) * 1e6:7.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=12.0, help="seconds per loop kind and row")
    parser.add_argument("--pairs", type=int, default=6, help="alternating bare/full pairs per row (the "
                        "machine's noise comes in episodes of seconds: short pairs see the same episode)")
    parser.add_argument("--no-rt", action="store_true", help="no SCHED_FIFO / pinning / mlockall")
    parser.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.inner:
        inner(args.seconds, args.pairs, not args.no_rt)
        return
    from tests.system.netns import network_namespace

    with network_namespace("rigbench") as ns:
        argv = [sys.executable, "-m", "bench.loop", "--inner", "--seconds", str(args.seconds),
                "--pairs", str(args.pairs)]
        argv += ["--no-rt"] if args.no_rt else []
        done = ns.run(argv, timeout=30 * args.seconds + 120, capture_output=True, text=True, cwd=ROOT)
        if done.returncode != 0:
            print(done.stderr)
            raise SystemExit(done.returncode)
        table(json.loads(done.stdout.strip().splitlines()[-1]))


if __name__ == "__main__":
    main()
