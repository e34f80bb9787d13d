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
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
from contextlib import ExitStack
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
port = BusPort(open_bus(settings), own_ids=protocol.rig_tx_ids(ValveLayout.FIVE_PORT))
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
out = {"idle_cpu": idle_cpu(2.0)}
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


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else float("nan")


def run_case(popen, run, config: str, settings: dict, seconds: float, lockstep: bool) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    python = str(ROOT / ".venv" / "bin" / "python")
    argv = [python, "-m", "rig.cli", "emulate", config, "--duration", str(seconds + 60)]
    if lockstep:
        argv.append("--lockstep")
    emulator = popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    try:
        ready = emulator.stdout.readline()
        if not ready.startswith("emulator ready"):
            raise SystemExit(f"emulator did not start: {ready!r} {emulator.stderr.read()}")
        client = run([python, "-c", CLIENT, json.dumps(settings), str(seconds), "1" if lockstep else "0",
                      str(emulator.pid)], timeout=seconds + 120, env=env, cwd=ROOT, capture_output=True, text=True)
        if client.returncode != 0:
            raise SystemExit(f"client failed: {client.stderr.strip()}")
        result = json.loads(client.stdout.strip().splitlines()[-1])
    finally:
        emulator.terminate()
        out, _ = emulator.communicate(timeout=30)
    result["summary"] = out.strip().splitlines()[-1] if out.strip() else ""
    return result


def print_tables(transport: str, realtime: dict, lockstep: dict) -> None:
    lat = [x * 1e6 for x in realtime["latencies"]]
    print(f"\nplant emulator over {transport} ({os.cpu_count()} cores, rig emulate and client as processes)\n")
    print(f"{'real time, 1 kHz SYNC + setpoint':<44}{'value':>12}{'goal':>10}")
    print(f"{'emulator CPU (utime+stime / wall)':<44}{realtime['cpu'] * 100:>11.1f}%{'<= 25%':>10}")
    print(f"{'emulator CPU idle (no SYNC, 1 ms advances)':<44}{realtime['idle_cpu'] * 100:>11.1f}%{'':>10}")
    print(f"{'cycles sent / answered within 0.8 ms':<44}{realtime['cycles']:>6d} / {len(lat):<5d}{'':>10}")
    print(f"{'SYNC -> last sensor frame, median':<44}{percentile(lat, 0.5):>9.0f} us{'< 1000':>10}")
    print(f"{'SYNC -> last sensor frame, p90':<44}{percentile(lat, 0.9):>9.0f} us")
    print(f"{'SYNC -> last sensor frame, p99':<44}{percentile(lat, 0.99):>9.0f} us")
    print(f"{'bad frames seen by the client':<44}{realtime['bad']:>12d}")
    speed = lockstep["cycles"] / lockstep["wall_s"]
    llat = [x * 1e6 for x in lockstep["latencies"]]
    print(f"\n{'lockstep (next SYNC as soon as answered)':<44}{'value':>12}{'goal':>10}")
    print(f"{'cycles per second':<44}{speed:>12.0f}")
    print(f"{'x real time (1 ms per cycle)':<44}{speed / 1000:>12.1f}{'>= 5x':>10}")
    print(f"{'emulator CPU':<44}{lockstep['cpu'] * 100:>11.1f}%")
    print(f"{'SYNC -> last sensor frame, median':<44}{percentile(llat, 0.5):>9.0f} us")
    print(f"{'missed cycles (no answer in 50 ms)':<44}{lockstep['missed']:>12d}")
    print(f"\nemulator real time: {realtime['summary']}\nemulator lockstep: {lockstep['summary']}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transport", choices=["udp", "vcan"], default="udp")
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each measured run")
    args = parser.parse_args()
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
        realtime = run_case(popen, run, config, settings, args.seconds, lockstep=False)
        lockstep = run_case(popen, run, config, settings, min(args.seconds, 5.0), lockstep=True)
    print_tables(args.transport, realtime, lockstep)


if __name__ == "__main__":
    main()
