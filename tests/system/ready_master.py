"""An independent master (python-can alone, none of our drivers) started the moment `rig emulate` says ready.

It sends NMT start, the rig's heartbeat every 0.1 s and SYNC with a counter every 1 ms on absolute
deadlines, and records, per SYNC, whether the encoder's and the pressures' TPDO carrying its counter
came back (an answer counts for the latest SYNC of that counter sent before it arrived). The issue's
measurement (#24): right after heavy work on the machine, 435 of the first 500 SYNCs were answered.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from rig.clock import cpu_ticks, stolen_fraction
from tests.system.netns import UDP_CAN_SETTINGS, NetNs
from tests.system.rig_processes import ROOT, UDP_CONFIG, rig_argv, stop

MASTER = r"""
import json, sys, time
import can
settings, syncs, setpoint = json.loads(sys.argv[1]), int(sys.argv[2]), json.loads(sys.argv[3])
bus = can.Bus(**settings)
bus.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in (0x190, 0x1A0)])
def message(ident, data):
    return can.Message(arbitration_id=ident, data=bytes(data), is_extended_id=False)
setpoints = [message(setpoint["id"], bytes.fromhex(data)) for data in setpoint["frames"]]
bus.send(message(0x000, [1, 0]))         # NMT start, all nodes
bus.send(message(0x701, [5]))
answered = {0x190: [False] * syncs, 0x1A0: [False] * syncs}
answered_at = {0x190: [0.0] * syncs, 0x1A0: [0.0] * syncs}
sent_at = [0.0] * syncs
latest = {}                              # counter -> index of the latest SYNC sent with it
def take(until):
    while True:
        msg = bus.recv(max(0.0, until - time.perf_counter()))
        if msg is None:
            return
        ident = msg.arbitration_id
        if ident in answered and len(msg.data) >= 1 and msg.data[-1] in latest:
            index = latest[msg.data[-1]]
            if not answered[ident][index]:
                answered[ident][index], answered_at[ident][index] = True, time.perf_counter()
        if time.perf_counter() >= until:
            return
start = time.perf_counter() + 0.005
for i in range(syncs):
    deadline = start + i * 1e-3
    take(deadline)
    if i % 100 == 0:
        bus.send(message(0x701, [5]))
    counter = i % 240 + 1
    latest[counter] = i
    sent_at[i] = time.perf_counter()
    bus.send(message(0x080, [counter]))
    if setpoints:                        # the valve's setpoint of this cycle: the piston moves
        bus.send(setpoints[i % len(setpoints)])
take(time.perf_counter() + 0.05)
latency = [max(answered_at[0x190][i], answered_at[0x1A0][i]) - sent_at[i]
           if answered[0x190][i] and answered[0x1A0][i] else None for i in range(syncs)]
print(json.dumps({"encoder": answered[0x190], "pressures": answered[0x1A0], "latency_s": latency}))
"""

SYNCS = 1000


def burn_cpus(seconds: float, processes: int = 2) -> list[subprocess.Popen]:
    """The CPU-heavy step: busy processes for `seconds` (they end by themselves)."""
    code = f"import time\nend = time.perf_counter() + {seconds}\nwhile time.perf_counter() < end: pass\n"
    return [subprocess.Popen([sys.executable, "-c", code]) for _ in range(processes)]


def setpoint_frames(count: int = 200, fraction: float = 0.3) -> dict:
    """Valve A's enabled setpoints through one period of a sine of `fraction` of the spool's stroke, as
    bytes for the master (it sends them in turn, one per SYNC); encoded by the DBC's codec, here."""
    from drivers.devices import ValveAmplifier
    from drivers.protocol import CanProtocol
    from rig.config import load_config

    valve = ValveAmplifier(CanProtocol(), None, 0)
    max_spool_m = load_config(UDP_CONFIG).plant.valve.max_spool_m
    frames = [valve.setpoint_frame(fraction * max_spool_m * math.sin(2 * math.pi * k / count)) for k in range(count)]
    return {"id": frames[0].arbitration_id, "frames": [bytes(frame.data).hex() for frame in frames]}


@dataclass(frozen=True)
class AfterReady:
    encoder: list[bool]      # per SYNC: the encoder's TPDO with its counter came back
    pressures: list[bool]
    latency_s: list[float | None]   # per SYNC: to the later of the two answers (None: not both answered)
    ready_s: float           # from starting `rig emulate` to its ready line
    output: str              # the emulator's ready line, then the rest of its output
    stolen: float = 0.0      # share of the CPU time the VM's hypervisor took while the master ran

    def answered(self) -> list[bool]:
        """Per SYNC: both the encoder and the pressures answered."""
        return [e and p for e, p in zip(self.encoder, self.pressures, strict=True)]


def answers_after_ready(ns: NetNs, config: Path = UDP_CONFIG, syncs: int = SYNCS, heavy_s: float = 0.0,
                        during: bool = False, move: bool = True) -> AfterReady:
    """Start `rig emulate` right after heavy_s of CPU-heavy work on every CPU (during: as it begins, so the
    emulator starts up on busy CPUs), the master at its ready line; move: it also sends valve A's setpoint
    after each SYNC (enabled, a slow sine), so the plant integrates a moving piston from the start."""
    burners = burn_cpus(heavy_s) if heavy_s > 0 else []
    if not during:
        for burner in burners:
            burner.wait(timeout=heavy_s + 60)
    started = time.perf_counter()
    emulator = ns.popen(rig_argv("emulate", str(config)), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                        text=True, cwd=ROOT)
    try:
        ready = emulator.stdout.readline()
        ready_s = time.perf_counter() - started
        if "ready" not in ready:
            raise RuntimeError(f"emulator did not get ready: {ready!r}")
        # The master at SCHED_FIFO on the last CPU, as the rig's loop runs: on a busy machine a master at normal
        # priority misses answers in its own socket queue, which says nothing about the emulator.
        realtime = ["chrt", "-f", "50", "taskset", "-c", str((os.cpu_count() or 1) - 1)] if os.geteuid() == 0 else []
        ticks = cpu_ticks()
        done = ns.run([*realtime, sys.executable, "-c", MASTER, json.dumps(UDP_CAN_SETTINGS), str(syncs),
                       json.dumps(setpoint_frames() if move else {"id": 0, "frames": []})],
                      timeout=120, cwd=ROOT)
        if done.returncode != 0:
            raise RuntimeError(f"master failed: {done.stderr}")
        result = json.loads(done.stdout)
        stolen = stolen_fraction(ticks) or 0.0
    finally:
        out, err = stop(emulator)
        for burner in burners:
            burner.wait(timeout=heavy_s + 60)
    return AfterReady(result["encoder"], result["pressures"], result["latency_s"], ready_s, ready + out + err, stolen)
