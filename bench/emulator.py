"""The plant emulator as a process: CPU use at 1 kHz, SYNC-to-sensor latency, lockstep speed.

Run (root; udp_multicast inside a private network namespace made here):
    .venv/bin/python -m bench.emulator [--seconds 10]
Over SocketCAN vcan0 inside User-mode Linux (slow guest: loose figures):
    ../shared/tools/uml-vcan/run -- .venv/bin/python -m bench.emulator --transport vcan --seconds 5

`rig emulate` and a client run as separate processes. The client is the rig's
side (drivers' SyncProducer, ValveAmplifier, Encoder, ...): NMT start, its
heartbeat, then SYNC + setpoint every 1 ms to absolute deadlines. It measures
the time from sending SYNC to receiving the cycle's last sensor frame
(encoder and pressures), and reads the emulator's CPU time from
/proc/<pid>/stat (utime + stime) over the run. Lockstep: the client sends the
next SYNC as soon as the previous answers and setpoint are through.

Before the emulator, the same client runs against a bare responder (the two TPDOs stamped
with each SYNC's counter, nothing else, on the emulator's CPU and priority): the transport's
and the machine's own floor, so that "emulator minus bare" is what the emulator adds.

The emulator asks for SCHED_FIFO on its CPU by itself (`rig emulate` does by
default); the client gets SCHED_FIFO 50 on the other CPU (chrt/taskset, as the
rig's loop would), unless --no-rt. Both receive only the ids they listen to.

After the ready line (--ready-trials, udp): an independent python-can master (tests/system/ready_master.py)
started the moment `rig emulate` says ready, on a quiet machine and right after a CPU-heavy step; the
share of its SYNCs answered by the encoder and the pressures per 0.5 s.

Foreign traffic (--foreign, on by default): a third process sends random
standard frames of ids nobody here uses, at 1k-8k frames/s, while the client
runs 1 kHz; the table gives the share of SYNCs answered within 0.8 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from tests.system.netns import UDP_CAN_SETTINGS, network_namespace

CLIENT = r"""
import json, os, statistics, sys, time
from controllers.types import ValveLayout
from drivers import (BusPort, Encoder, FrameRouter, HeartbeatProducer, NmtMaster, NmtState, PressureSensors,
                     CanProtocol, SyncProducer, ValveAmplifier, open_bus)
settings, seconds, lockstep, pid = json.loads(sys.argv[1]), float(sys.argv[2]), sys.argv[3] == "1", int(sys.argv[4])
period = 1e-3


protocol = CanProtocol()
layout = ValveLayout.FIVE_PORT
port = BusPort(open_bus(settings), own_ids=protocol.rig_tx_ids(layout),
               accept_ids=protocol.device_tx_ids(layout) | {protocol.ids.estop})
router = FrameRouter(protocol, port.health)
encoder, pressures, valve = Encoder(protocol), PressureSensors(protocol), ValveAmplifier(protocol, port, 0)
router.attach(encoder, pressures, valve)
sync, nmt = SyncProducer(protocol, port), NmtMaster(protocol, port)
beat = HeartbeatProducer(protocol, port, "rig", period_s=0.1)
beat.state = NmtState.OPERATIONAL

def cpu_s():
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

def idle_cpu(span):
    c0, t0 = cpu_s(), time.perf_counter()
    end = t0 + span
    while time.perf_counter() < end:
        beat.tick(); router.receive_until(port, time.monotonic() + 0.05)
    return (cpu_s() - c0) / (time.perf_counter() - t0)

nmt.start()
warm_end = time.monotonic() + 1.0
while time.monotonic() < warm_end:
    beat.tick(); router.receive_until(port, time.monotonic() + 0.02)
out = {"idle_cpu": idle_cpu(2.0) if sys.argv[5] == "1" else float("nan")}
latencies, missed, cycles = [], 0, 0
c0, t0 = cpu_s(), time.perf_counter()
end = t0 + seconds
next_t = t0
while True:
    now = time.perf_counter()
    if now >= end:
        break
    beat.tick()
    sent = time.perf_counter()
    c = sync.send()
    done = lambda: encoder.fresh(c) and pressures.fresh(c)
    router.receive_until(port, time.monotonic() + (0.05 if lockstep else 0.8 * period), done)
    if done():
        latencies.append(time.perf_counter() - sent)
    else:
        missed += 1
    valve.send_setpoint(2e-4 if (cycles // 500) % 2 == 0 else -2e-4)
    cycles += 1
    if not lockstep:
        next_t += period
        pause = next_t - time.perf_counter()
        if pause > 0:
            time.sleep(pause)
        else:
            next_t = time.perf_counter()
wall = time.perf_counter() - t0
out.update(cpu=(cpu_s() - c0) / wall, cycles=cycles, wall_s=wall, missed=missed, latencies=latencies,
           bad=port.health.frames_bad)
port.close()
print(json.dumps(out), flush=True)
"""

# Random standard frames of ids the rig's nodes do not use, at a rate, until killed.
FOREIGN = r"""
import json, random, sys, time
import can
from controllers.types import ValveLayout
from drivers import CanProtocol, open_bus
settings, rate = json.loads(sys.argv[1]), float(sys.argv[2])
protocol = CanProtocol()
layout = ValveLayout.FIVE_PORT
used = protocol.rig_tx_ids(layout) | protocol.device_tx_ids(layout) | {protocol.ids.estop}
used |= {0x580 + n for n in (0x10, 0x20, 0x30)} | {0x600 + n for n in (0x10, 0x20, 0x30)}
ids = [i for i in range(0x800) if i not in used]
rng = random.Random(7)
bus = open_bus(settings)
frames = [can.Message(arbitration_id=rng.choice(ids), data=bytes(rng.randrange(256) for _ in range(rng.randrange(9))),
                      is_extended_id=False) for _ in range(4096)]
per_ms, k, sent = rate / 1000.0, 0, 0.0
next_t = time.perf_counter()
while True:
    sent += per_ms
    while sent >= 1.0:
        bus.send(frames[k % len(frames)]); k += 1; sent -= 1.0
    next_t += 1e-3
    pause = next_t - time.perf_counter()
    if pause > 0:
        time.sleep(pause)
"""
FOREIGN_RATES = (0, 1000, 2000, 3000, 5000, 8000)

# The transport's own floor: a process that answers each SYNC with the same two TPDOs (the
# emulator's PreparedFrame, stamped with the SYNC's counter) and does nothing else, on the
# emulator's CPU and priority. Emulator minus this is what the emulator adds.
BARE = r"""
import json, os, sys
from drivers import CanProtocol, open_bus
from plant_emulator.node_devices import TPDO_MESSAGES, PreparedFrame
settings, rt = json.loads(sys.argv[1]), sys.argv[2] == "1"
if rt:
    os.sched_setaffinity(0, {0})
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(40))
    os.mlockall(os.MCL_CURRENT | os.MCL_FUTURE) if hasattr(os, "mlockall") else None
protocol = CanProtocol()
bus = open_bus(settings)
encoder, pressures = PreparedFrame(protocol, TPDO_MESSAGES["encoder"]), PreparedFrame(protocol, TPDO_MESSAGES["pressures"])
encoder.fill(0)
pressures.fill(3e5, 3e5, 6e5)
sync_id = protocol.ids.sync
print("bare responder ready", flush=True)
while True:
    msg = bus.recv(1.0)
    if msg is None or msg.arbitration_id != sync_id or msg.is_extended_id:
        continue
    counter = msg.data[0] if msg.data else 0
    bus.send(encoder.stamp(counter))
    bus.send(pressures.stamp(counter))
"""


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else float("nan")


def run_case(popen, run, config: str, settings: dict, seconds: float, lockstep: bool, rt: bool = True,
             foreign_rate: float = 0.0, idle: bool = True, bare: bool = False) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    python = str(ROOT / ".venv" / "bin" / "python")
    argv = [python, "-m", "rig.cli", "emulate", config, "--duration", str(seconds + 60)]
    if bare:
        argv = [python, "-c", BARE, json.dumps(settings), "1" if rt else "0"]
    if lockstep:
        argv.append("--lockstep")
    if not rt:
        argv += ["--set", "loop.realtime.enabled=false"]
    client_prefix = ["chrt", "-f", "50", "taskset", "-c", str((os.cpu_count() or 1) - 1)] if rt and not lockstep else []
    emulator = popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    noise = None
    try:
        ready = emulator.stdout.readline()
        if not ready.startswith(("emulator ready", "bare responder ready")):
            raise SystemExit(f"emulator did not start: {ready!r} {emulator.stderr.read()}")
        if foreign_rate:
            noise = popen([python, "-c", FOREIGN, json.dumps(settings), str(foreign_rate)], env=env, cwd=ROOT,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        client = run([*client_prefix, python, "-c", CLIENT, json.dumps(settings), str(seconds), "1" if lockstep else "0",
                      str(emulator.pid), "1" if idle else "0"], timeout=seconds + 120, env=env, cwd=ROOT,
                     capture_output=True, text=True)
        if client.returncode != 0:
            raise SystemExit(f"client failed: {client.stderr.strip()}")
        result = json.loads(client.stdout.strip().splitlines()[-1])
    finally:
        if noise is not None:
            noise.terminate()
            noise.wait(10)
        emulator.terminate()
        out, _ = emulator.communicate(timeout=30)
    result["summary"] = out.strip().splitlines()[-1] if out.strip() else ""
    result["ready"] = ready.strip()
    return result


def foreign_curve(popen, run, config: str, settings: dict, seconds: float, rt: bool) -> list[tuple[int, dict]]:
    return [(rate, run_case(popen, run, config, settings, seconds, lockstep=False, rt=rt, foreign_rate=rate,
                            idle=False)) for rate in FOREIGN_RATES]


def print_foreign(curve: list[tuple[int, dict]]) -> None:
    print(f"\n{'foreign frames/s (random ids, DLC 0-8)':<40}{'SYNCs':>7}{'answered':>10}{'p50 us':>9}{'p99 us':>9}"
          f"{'goal':>12}")
    for rate, r in curve:
        lat = [x * 1e6 for x in r["latencies"]]
        share = len(lat) / max(1, r["cycles"])
        goal = ">= 99 %" if rate == 3000 else ""
        print(f"{rate:<40d}{r['cycles']:>7d}{share * 100:>9.1f}%{percentile(lat, 0.5):>9.0f}{percentile(lat, 0.99):>9.0f}"
              f"{goal:>12}")
    print(f"emulator at 8k/s: {curve[-1][1]['summary']}")


def print_tables(transport: str, realtime: dict, lockstep: dict, bare: dict | None = None) -> None:
    lat = [x * 1e6 for x in realtime["latencies"]]
    print(f"\nplant emulator over {transport} ({os.cpu_count()} cores, rig emulate and client as processes)\n")
    print(f"{'real time, 1 kHz SYNC + setpoint':<44}{'value':>12}{'goal':>10}")
    print(f"{'emulator CPU (utime+stime / wall)':<44}{realtime['cpu'] * 100:>11.1f}%{'<= 25%':>10}")
    print(f"{'emulator CPU idle (no SYNC, 1 ms advances)':<44}{realtime['idle_cpu'] * 100:>11.1f}%{'':>10}")
    print(f"{'cycles sent / answered within 0.8 ms':<44}{realtime['cycles']:>6d} / {len(lat):<5d}{'':>10}")
    print(f"{'SYNC -> last sensor frame, median':<44}{percentile(lat, 0.5):>9.0f} us{'< 1000':>10}")
    print(f"{'SYNC -> last sensor frame, p90':<44}{percentile(lat, 0.9):>9.0f} us")
    print(f"{'SYNC -> last sensor frame, p99':<44}{percentile(lat, 0.99):>9.0f} us{'<= 200':>10}")
    print(f"{'bad frames seen by the client':<44}{realtime['bad']:>12d}")
    if bare is not None:
        floor = [x * 1e6 for x in bare["latencies"]]
        print(f"\n{'SYNC -> last sensor frame, us':<44}{'p50':>7s}{'p90':>7s}{'p99':>7s}{'p99.9':>7s}{'answered':>10s}")
        for name, values, r in (("bare responder (the transport's floor)", floor, bare),
                                ("rig emulate", lat, realtime)):
            print(f"{name:<44}" + "".join(f"{percentile(values, q):7.0f}" for q in (0.5, 0.9, 0.99, 0.999))
                  + f"{len(values) / max(1, r['cycles']) * 100:9.1f}%")
        print(f"{'ratio emulator / bare':<44}" + "".join(
            f"{percentile(lat, q) / percentile(floor, q):7.2f}" for q in (0.5, 0.9, 0.99, 0.999)))
        print(f"{'emulator minus bare, us':<44}" + "".join(
            f"{percentile(lat, q) - percentile(floor, q):7.0f}" for q in (0.5, 0.9, 0.99, 0.999)))
    speed = lockstep["cycles"] / lockstep["wall_s"]
    llat = [x * 1e6 for x in lockstep["latencies"]]
    print(f"\n{'lockstep (next SYNC as soon as answered)':<44}{'value':>12}{'goal':>10}")
    print(f"{'cycles per second':<44}{speed:>12.0f}")
    print(f"{'x real time (1 ms per cycle)':<44}{speed / 1000:>12.1f}{'>= 5x':>10}")
    print(f"{'emulator CPU':<44}{lockstep['cpu'] * 100:>11.1f}%")
    print(f"{'SYNC -> last sensor frame, median':<44}{percentile(llat, 0.5):>9.0f} us")
    print(f"{'missed cycles (no answer in 50 ms)':<44}{lockstep['missed']:>12d}")
    print(f"\nemulator real time: {realtime['summary']}\nemulator lockstep: {lockstep['summary']}")
    print(f"{realtime['ready']}")


READY_SYNCS = 2000
READY_WINDOW = 500      # SYNCs at 1 kHz: 0.5 s
READY_CONDITIONS = (("quiet", 0.0, False), ("after CPU-heavy 4 s", 4.0, False), ("during CPU-heavy 4 s", 4.0, True))


@dataclass(frozen=True)
class ReadyTrial:
    condition: str
    ready_s: float          # start-up to the ready line (wall)
    warm_up: str            # what the ready line says of the warm-up
    rates: list[float]      # % of SYNCs answered by the encoder and the pressures, per 0.5 s after ready
    stale: int              # SYNCs the emulator found too stale to answer (its summary)
    latency_us: tuple[float, float, float]   # SYNC -> both answers: max of the first 100, p99 of 0-0.5 s, of the last 0.5 s


def ready_trials(ns, trials: int) -> list[ReadyTrial]:
    """Each condition `trials` times, interleaved (a slow spell of the machine spreads over all of them)."""
    import re

    from tests.system.ready_master import answers_after_ready

    rows = []
    for _ in range(trials):
        for condition, heavy_s, during in READY_CONDITIONS:
            got = answers_after_ready(ns, syncs=READY_SYNCS, heavy_s=heavy_s, during=during)
            both = got.answered()
            rates = [100.0 * sum(both[i : i + READY_WINDOW]) / READY_WINDOW for i in range(0, READY_SYNCS, READY_WINDOW)]
            warm = re.search(r"warmed up in ([0-9.]+ s)", got.output)
            stale = re.search(r"(\d+) too stale to answer", got.output)
            us = [x * 1e6 if x is not None else float("inf") for x in got.latency_s]
            latency = (max(us[:100]), percentile(us[:READY_WINDOW], 0.99), percentile(us[-READY_WINDOW:], 0.99))
            rows.append(ReadyTrial(condition, got.ready_s, warm.group(1) if warm else "-", rates,
                                   int(stale.group(1)) if stale else -1, latency))
    return rows


def print_ready(rows: list[ReadyTrial]) -> None:
    windows = "".join(f" {f'{i * 0.5:.1f}-{(i + 1) * 0.5:.1f} s':>10}" for i in range(READY_SYNCS // READY_WINDOW))
    print("\nSYNCs answered (encoder and pressures) per 0.5 s after the ready line, master at SCHED_FIFO sending "
          "SYNC + valve setpoint (piston moving) at 1 kHz; latency SYNC -> both answers (inf: one missing):")
    print(f"{'trial':<26}{'to ready s':>11}{'warm-up':>9}{windows}{'first 1000':>11}{'stale':>6}"
          f"{'max us 1-100':>13}{'p99 us first':>13}{'p99 us last':>12}")
    for k, row in enumerate(rows, 1):
        first = (row.rates[0] + row.rates[1]) / 2
        print(f"{f'{k} {row.condition}':<26}{row.ready_s:>11.2f}{row.warm_up:>9}"
              + "".join(f" {rate:9.1f}%" for rate in row.rates) + f"{first:>10.1f}%{row.stale:>6d}"
              + f"{row.latency_us[0]:>13.0f}{row.latency_us[1]:>13.0f}{row.latency_us[2]:>12.0f}")
    for condition, _, _ in READY_CONDITIONS:
        times = sorted(row.ready_s for row in rows if row.condition == condition)
        print(f"median start-up to ready, {condition}: {times[len(times) // 2]:.2f} s over {len(times)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transport", choices=["udp", "vcan"], default="udp")
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each measured run")
    parser.add_argument("--no-rt", action="store_true", help="emulator and client at normal priority")
    parser.add_argument("--no-foreign", action="store_true", help="skip the foreign-traffic curve")
    parser.add_argument("--foreign-seconds", type=float, default=4.0, help="length of each foreign-traffic run")
    parser.add_argument("--ready-trials", type=int, default=3,
                        help="trials per condition of the answer rate after the ready line (udp; 0 skips)")
    parser.add_argument("--only-ready", action="store_true", help="only the answer rate after the ready line (udp)")
    args = parser.parse_args()
    rt = not args.no_rt
    curve = ready = None
    if args.only_ready:
        with network_namespace("hilbench") as ns:
            print_ready(ready_trials(ns, max(1, args.ready_trials)))
        return
    with ExitStack() as stack:
        if args.transport == "udp":
            ns = stack.enter_context(network_namespace("hilbench"))
            popen, run = ns.popen, ns.run
            config, settings = "configs/emulator-udp.yaml", UDP_CAN_SETTINGS
        else:
            if not Path("/sys/class/net/vcan0").exists():
                raise SystemExit("no vcan0 here: run inside ../shared/tools/uml-vcan/run")
            popen, run = subprocess.Popen, subprocess.run
            config, settings = "configs/emulator-vcan.yaml", {"interface": "socketcan", "channel": "vcan0"}
        bare = run_case(popen, run, config, settings, args.seconds, lockstep=False, rt=rt, idle=False, bare=True)
        realtime = run_case(popen, run, config, settings, args.seconds, lockstep=False, rt=rt)
        lockstep = run_case(popen, run, config, settings, min(args.seconds, 5.0), lockstep=True, rt=rt)
        if not args.no_foreign:
            curve = foreign_curve(popen, run, config, settings, args.foreign_seconds, rt)
        if args.transport == "udp" and args.ready_trials > 0:
            ready = ready_trials(ns, args.ready_trials)
    print_tables(args.transport, realtime, lockstep, bare)
    if curve is not None:
        print_foreign(curve)
    if ready is not None:
        print_ready(ready)


if __name__ == "__main__":
    main()
