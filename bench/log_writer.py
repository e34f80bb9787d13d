"""Run-log costs, measured in one run: `.venv/bin/python -m bench.log_writer [--seconds 10]`.

1. In-loop cost of write_cycle at 1 kHz (paced to absolute deadlines, 5 CAN
   frames a cycle) for the in-process writer at several chunk sizes and for the
   separate-process writer: median, p99, max, stalls over 0.5 ms, MB/minute.
2. Simulation: 2000 cycles as fast as possible, open to close, per writer.
3. 60 s at 1 kHz: read_run time, conversion to .rrd time.
4. LiveView.write_cycle cost at 1 kHz while its thread sends columns.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from logs.reader import read_run
from logs.record import CanFrame, CycleRecord
from logs.writer import InProcessLogWriter, LogWriter

STALL_S = 0.5e-3
PERIOD_S = 1e-3


def _record(i: int) -> CycleRecord:
    t = i * PERIOD_S
    return CycleRecord(
        cycle=i, t_s=t, theta1_m=0.1 * math.sin(t), theta2_mps=0.1 * math.cos(t), theta3_mps2=-0.1 * math.sin(t), omega=0.3,
        position_m=0.1 * math.sin(t - 0.01), velocity_mps=0.1 * math.cos(t), acceleration_mps2=-0.1 * math.sin(t),
        pressure_a_pa=3e5 + 1e5 * math.sin(t), pressure_b_pa=3e5 - 1e5 * math.sin(t), pressure_supply_pa=6e5,
        command_a_m=1e-3 * math.cos(t), sent_a_m=1e-3 * math.cos(t), spool_actual_a_m=1e-3 * math.cos(t - 0.002),
        lateness_s=1e-5, compute_s=3e-5, age_encoder_s=2e-4, age_pressure_s=3e-4, age_valve_s=3e-4, frames_received=5,
    )


def _frames(i: int) -> list[CanFrame]:
    t = i * PERIOD_S
    return [CanFrame(t + 1e-5 * k, 0x181 + k, bytes(8) if k < 4 else bytes(4)) for k in range(5)]


def _percentiles(costs_s: np.ndarray) -> str:
    us = costs_s * 1e6
    return f"{np.median(us):8.1f} {np.percentile(us, 99):8.1f} {us.max():9.1f} {int(np.sum(costs_s > STALL_S)):7d}"


def _wait_until(deadline: float, spin_s: float) -> None:
    """Sleep to the deadline; with spin_s > 0 sleep to deadline - spin_s and spin the rest (warm CPU)."""
    pause = deadline - spin_s - time.monotonic()
    if pause > 0:
        time.sleep(pause)
    while spin_s > 0 and time.monotonic() < deadline:
        pass


def paced(writer_factory, path: Path, seconds: float, spin_s: float = 0.0) -> tuple[np.ndarray, float]:
    n = int(seconds / PERIOD_S)
    records = [_record(i) for i in range(n)]
    frames = [_frames(i) for i in range(n)]
    costs = np.empty(n)
    writer = writer_factory(path)
    clock = time.perf_counter
    deadline = time.monotonic()
    for i in range(n):
        start = clock()
        writer.write_cycle(records[i], frames[i])
        costs[i] = clock() - start
        deadline += PERIOD_S
        _wait_until(deadline, spin_s)
    writer.close()
    if writer.failed:
        raise RuntimeError(writer.failed)
    mb_per_min = path.stat().st_size / 1e6 / seconds * 60.0
    return costs, mb_per_min


def unpaced(writer_factory, path: Path, n: int) -> float:
    records = [_record(i) for i in range(n)]
    frames = [_frames(i) for i in range(n)]
    start = time.perf_counter()
    writer = writer_factory(path)
    for record, cycle_frames in zip(records, frames, strict=True):
        writer.write_cycle(record, cycle_frames)
    writer.close()
    return time.perf_counter() - start


def _factories() -> dict[str, object]:
    def in_process(chunk: int):
        return lambda p: InProcessLogWriter.open(p, "bench: 1\n", {}, "bench", {}, chunk_size=chunk)

    def process(chunk: int):
        return lambda p: LogWriter.open(p, "bench: 1\n", {}, "bench", {}, chunk_size=chunk)

    return {
        "in-process, 64 KiB chunks": in_process(64 << 10),
        "in-process, 256 KiB chunks": in_process(256 << 10),
        "in-process, 1 MiB chunks": in_process(1 << 20),
        "process + pipe, 256 KiB chunks": process(256 << 10),
        "process + pipe, 1 MiB chunks": process(1 << 20),
    }


def bench_live(seconds: float, tmp: Path) -> np.ndarray:
    import rerun as rr

    from logs.live import LiveView

    rec = rr.RecordingStream("bench_live")
    rec.save(str(tmp / "live.rrd"))
    view = LiveView(recording=rec)
    n = int(seconds / PERIOD_S)
    records = [_record(i) for i in range(n)]
    costs = np.empty(n)
    deadline = time.monotonic()
    for i in range(n):
        start = time.perf_counter()
        view.write_cycle(records[i])
        costs[i] = time.perf_counter() - start
        deadline += PERIOD_S
        pause = deadline - time.monotonic()
        if pause > 0:
            time.sleep(pause)
    view.close()
    rec.disconnect()
    return costs


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=10.0, help="paced run length per writer variant")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-logging-") as tmp_name:
        tmp = Path(tmp_name)
        for spin_s, how in ((0.0, "sleep to deadline"), (2e-4, "sleep, then spin the last 0.2 ms")):
            print(f"write_cycle in the loop at 1 kHz, 5 frames/cycle, {args.seconds:.0f} s each, {how} (us)")
            print(f"{'writer':34s} {'median':>8s} {'p99':>8s} {'max':>9s} {'>0.5ms':>7s} {'MB/min':>7s}")
            for name, factory in _factories().items():
                costs, mb = paced(factory, tmp / "paced.mcap", args.seconds, spin_s)
                print(f"{name:34s} {_percentiles(costs)} {mb:7.2f}")
            print()

        print("simulation: 2000 cycles unpaced, open..close (ms)")
        for name, factory in _factories().items():
            times = [unpaced(factory, tmp / "sim.mcap", 2000) for _ in range(3)]
            print(f"{name:34s} {1e3 * min(times):8.1f}  (best of 3; budget at 50x real time: 40 ms)")

        path = tmp / "sixty.mcap"
        unpaced(_factories()["in-process, 256 KiB chunks"], path, 60_000)
        reads = []
        for _ in range(3):
            start = time.perf_counter()
            run = read_run(path)
            reads.append(time.perf_counter() - start)
        from logs.rerun_convert import save_rrd

        start = time.perf_counter()
        save_rrd(path, tmp / "sixty.rrd")
        convert = time.perf_counter() - start
        print("\n60 s at 1 kHz (60000 cycles, 300000 frames)")
        print(f"{'file size':34s} {path.stat().st_size / 1e6:8.2f} MB")
        print(f"{'read_run':34s} {min(reads):8.3f} s (best of 3, {run.n_cycles} cycles)")
        print(f"{'to .rrd (read + convert + save)':34s} {convert:8.3f} s  (budget 3 s)")

        costs = bench_live(min(args.seconds, 5.0), tmp)
        print("\nLiveView.write_cycle at 1 kHz, thread sending every 100 ms (us)")
        print(f"{'':34s} {'median':>8s} {'p99':>8s} {'max':>9s} {'>0.5ms':>7s}")
        print(f"{'LiveView -> .rrd sink':34s} {_percentiles(costs)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
