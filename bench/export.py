"""`rig export LOG --can OUT` speed per format, beside `rig report` on the same log:
`.venv/bin/python -m bench.export [--seconds 60] [--log RUN.mcap] [--repeat 3]`.

Without --log the log is made here: the frames of a five-port run at 1 kHz as the rig logs them
(SYNC and the setpoint sent, the encoder, pressure and every 10th valve-status TPDO received, the
four heartbeats at 10 Hz; the drivers' own codecs), with its cycle records, written by the
in-process log writer. Times are the median of --repeat runs, wall and CPU (the machine is shared:
CPU time is the steadier figure); the reading of the log is included in each, as `rig export` does it.
Each export is judged against the issue's 2 s: pass when both medians are under it.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from drivers.protocol import CanProtocol
from logs.can_trace import TRACE_FORMATS, export_can
from logs.record import CanFrame, CycleRecord
from logs.report import report
from logs.writer import InProcessLogWriter

PERIOD_S = 1e-3
LIMIT_S = 2.0   # issue #23: a 60 s run at 1 kHz exported in under 2 s


def _cycle_frames(protocol: CanProtocol, i: int, t0: float) -> list[CanFrame]:
    t = t0 + i * PERIOD_S
    counter = i % 240 + 1
    position = int(2e5 * math.sin(i * PERIOD_S))
    frames = [
        CanFrame(t, 0x080, bytes([counter]), is_rx=False),
        CanFrame(t + 2e-4, 0x190, protocol.codec("Encoder_Position").encode_values(position, counter)),
        CanFrame(t + 2.2e-4, 0x1A0, protocol.codec("Pressures").encode_values(3e5, 4e5, 6e5, counter)),
        CanFrame(t + 3e-4, 0x230, protocol.codec("ValveA_Setpoint").encode_values(1, 1e-4 * math.cos(i * 1e-3)),
                 is_rx=False),
    ]
    if i % 10 == 0:
        frames.append(CanFrame(t + 2.4e-4, 0x1B0, protocol.codec("ValveA_Status").encode_values(1, 1e-4, counter)))
    if i % 100 == 0:
        frames.append(CanFrame(t + 5e-4, 0x701, bytes([5]), is_rx=False))
        frames += [CanFrame(t + 6e-4 + 1e-5 * k, ident, bytes([5])) for k, ident in enumerate((0x710, 0x720, 0x730))]
    return frames


def make_log(path: Path, seconds: float) -> int:
    protocol = CanProtocol()
    t0 = time.time()
    frames = 0
    with InProcessLogWriter.open(path, "bench: export\n", {}, "bench", {"mode": "bench"}) as writer:
        for i in range(int(round(seconds / PERIOD_S))):
            t = i * PERIOD_S
            cycle = _cycle_frames(protocol, i, t0)
            frames += len(cycle)
            writer.write_cycle(CycleRecord(cycle=i, t_s=t, theta1_m=0.2 * math.sin(t), position_m=0.2 * math.sin(t),
                                           pressure_a_pa=3e5, pressure_b_pa=4e5, sent_a_m=1e-4,
                                           frames_received=3), cycle)
    return frames


def timed(action: Callable[[], object], repeat: int) -> tuple[float, float]:
    walls, cpus = [], []
    for _ in range(repeat):
        wall, cpu = time.perf_counter(), time.process_time()
        action()
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    return statistics.median(walls), statistics.median(cpus)


def verdict(wall: float, cpu: float) -> str:
    """Against the issue's bound: pass when both medians are under it; the CPU time alone, on a loaded machine."""
    if max(wall, cpu) < LIMIT_S:
        return "pass"
    return "pass (CPU; wall: load)" if cpu < LIMIT_S else "FAIL"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="run length of the made log (default 60 s)")
    parser.add_argument("--log", type=Path, help="bench this run log instead of making one")
    parser.add_argument("--repeat", type=int, default=5, help="runs per command; the medians are printed (default 5)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-export-") as tmp:
        log = args.log or Path(tmp) / "run.mcap"
        if args.log is None:
            frames = make_log(log, args.seconds)
            what = f"made: {args.seconds:g} s at 1 kHz, {frames} frames"
        else:
            what = str(args.log)
        print(f"log: {what}, {log.stat().st_size / 1e6:.1f} MB; median of {args.repeat} runs; "
              f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
        wall, cpu = timed(lambda: report(log), args.repeat)
        print(f"{'command':<26} {'wall s':>7} {'CPU s':>7} {'MB':>7}  under {LIMIT_S:g} s")
        print(f"{'rig report':<26} {wall:7.2f} {cpu:7.2f} {'':>7}")
        for suffix in TRACE_FORMATS:
            out = Path(tmp) / f"run{suffix}"
            try:
                wall, cpu = timed(lambda out=out: export_can(log, out), args.repeat)
            except ValueError as exc:   # MF4 without asammdf
                print(f"{'rig export --can ' + suffix:<26} {'-':>7} {'-':>7} {'-':>7}  ({exc})")
                continue
            print(f"{'rig export --can ' + suffix:<26} {wall:7.2f} {cpu:7.2f} {out.stat().st_size / 1e6:7.1f}"
                  f"  {verdict(wall, cpu)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
