"""`rig emulate` and a small rig-side client as separate processes over a real python-can transport.

udp_multicast runs inside a private network namespace (netns fixture); the
same test over SocketCAN vcan0 runs inside User-mode Linux:
    ../shared/tools/uml-vcan/run -- .venv/bin/python -m pytest -m vcan tests/system -q
The client uses the drivers' rig-side classes only: NMT start, the rig's
heartbeat, SYNC + setpoints each cycle; then it falls silent and watches the
valve go to its safe position by itself.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import pytest

from tests.system.guest_gate import skip_unless_the_guest_can_run_a_loop
from tests.system.netns import NetNs

ROOT = Path(__file__).resolve().parents[2]
PYTHON = str(ROOT / ".venv" / "bin" / "python") if (ROOT / ".venv" / "bin" / "python").exists() else sys.executable

CLIENT = r"""
import json, statistics, sys, time
from controllers.types import ValveLayout
from drivers import (BusPort, EmcyMonitor, Encoder, FrameRouter, HeartbeatMonitor, HeartbeatProducer, NmtMaster,
                     NmtState, PressureSensors, CanProtocol, SyncProducer, ValveAmplifier, open_bus)
settings, period, heartbeat_timeout = json.loads(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
layout = ValveLayout.FIVE_PORT
protocol = CanProtocol()


port = BusPort(open_bus(settings), own_ids=protocol.rig_tx_ids(layout))
router = FrameRouter(protocol, port.health)
encoder, pressures, valve = Encoder(protocol), PressureSensors(protocol), ValveAmplifier(protocol, port, 0)
emcy = EmcyMonitor(protocol, ["encoder", "pressures", "valve_a"])
devices = HeartbeatMonitor(protocol, dict.fromkeys(["encoder", "pressures", "valve_a"], 1.0))
router.attach(encoder, pressures, valve, emcy, devices)
sync, nmt = SyncProducer(protocol, port), NmtMaster(protocol, port)
beat = HeartbeatProducer(protocol, port, "rig", period_s=0.1)
beat.state = NmtState.OPERATIONAL
beat.boot_up()
out = {}

nmt.start()
deadline = time.monotonic() + 5.0
while time.monotonic() < deadline:
    beat.tick()
    router.receive_until(port, time.monotonic() + 0.02)
    if all(devices.status(r).state == NmtState.OPERATIONAL for r in ("encoder", "pressures", "valve_a")):
        break
out["operational"] = {r: devices.status(r).state for r in ("encoder", "pressures", "valve_a")}

def cycles(n, spool, heartbeat=True):
    answered, latencies = 0, []
    next_t = time.perf_counter()
    for _ in range(n):
        before_beat = time.monotonic()   # stamped before the send: a stall after it cannot make the trip look early
        if heartbeat and beat.tick():
            out["last_beat"] = before_beat
        sent = time.perf_counter()
        c = sync.send()
        done = lambda: encoder.fresh(c) and pressures.fresh(c)
        router.receive_until(port, time.monotonic() + 5 * period, done)
        if done():
            answered += 1
            latencies.append(time.perf_counter() - sent)
        valve.send_setpoint(spool)
        next_t += period
        pause = next_t - time.perf_counter()
        if pause > 0:
            router.receive_until(port, time.monotonic() + pause)
        else:
            next_t = time.perf_counter()
    return answered, latencies

n = int(round(0.3 / period))
cycles(20, 0.0)
position = lambda: encoder.read().position_m if encoder.read() else None
start_m = position()
answered, latencies = cycles(n, 0.4e-3)
forward_m = position()
answered_b, latencies_b = cycles(2 * n, -0.4e-3)
back_m = position()
latencies += latencies_b or [float("inf")]
out.update(cycles=3 * n, answered=answered + answered_b, start_m=start_m, forward_m=forward_m, back_m=back_m,
           latency_median_s=statistics.median(latencies), within_period=sum(l <= period for l in latencies))
status = valve.latest
out["enabled_before"] = bool(status and status.enabled and not status.safe_position)

# The rig falls silent (no heartbeat) but keeps cycling: the valve must go safe by itself.
last_beat = out.pop("last_beat")
tripped_after = None
limit = last_beat + heartbeat_timeout + 3.0
while time.monotonic() < limit:
    cycles(1, 0.4e-3, heartbeat=False)
    if tripped_after is None and "valve_a" in emcy.active:
        tripped_after = time.monotonic() - last_beat
        safe_from = time.monotonic()
    if tripped_after is not None and time.monotonic() > safe_from + 0.2:   # a few valve status frames later
        break
event = emcy.active.get("valve_a")
out.update(tripped_after_s=tripped_after, emcy_code=event.error_code if event else None,
           valve_state=devices.status("valve_a").state, bad=port.health.frames_bad)
port.close()
print(json.dumps(out), flush=True)
"""


def _emulator(popen: Callable[..., subprocess.Popen], config: str, extra: Sequence[str] = (),
              duration_s: float = 60.0) -> subprocess.Popen:
    """duration_s: a guard only (each case ends it with SIGTERM once its client is done)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return popen([PYTHON, "-m", "rig.cli", "emulate", config, "--duration", f"{duration_s:g}", *extra],
                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)


def _wait_ready(process: subprocess.Popen, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    line = process.stdout.readline()   # blocks; the process prints it or dies
    if time.monotonic() > deadline or not line.startswith("emulator ready"):
        process.kill()
        raise AssertionError(f"emulator not ready: {line!r} {process.stderr.read()}")
    return line


def _run_case(popen: Callable[..., subprocess.Popen], run: Callable[..., subprocess.CompletedProcess],
              config: str, settings: dict, period_s: float, latency_bound_s: float, ready_timeout_s: float,
              realtime: bool = True, duration_s: float = 60.0) -> None:
    """realtime: also the timing figures (answers within five periods, the median latency, how soon the
    valve goes safe), which depend on how loaded the machine is; without it, only what the protocol does."""
    emulator = _emulator(popen, config, duration_s=duration_s)
    try:
        ready = _wait_ready(emulator, ready_timeout_s)
        assert "pre-operational until NMT start" in ready
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        client = run([PYTHON, "-c", CLIENT, json.dumps(settings), str(period_s), "0.3"],
                     timeout=120, env=env, cwd=ROOT, capture_output=True, text=True)
        assert client.returncode == 0, client.stderr
        result = json.loads(client.stdout.strip().splitlines()[-1])
        emulator.send_signal(signal.SIGTERM)
        out, err = emulator.communicate(timeout=30)
    finally:
        if emulator.poll() is None:
            emulator.kill()
            emulator.wait(timeout=10)
    assert emulator.returncode == 0, err
    summary = out.strip().splitlines()[-1]
    assert summary.startswith("emulator stopped (SIGTERM)") and "heartbeat trips" in summary

    # NMT start took every device to operational.
    assert set(result["operational"].values()) == {5}
    # SYNC in -> encoder and pressures out, echoing the counter; in real time, mostly within a period.
    # (Not in real time: the node leaves unanswered a SYNC it reads over two periods late, which a loaded
    # machine's stalls of its process make as often as they come: 900 of 900 alone, under 90 % under load.)
    assert result["answered"] >= (0.9 * result["cycles"] if realtime else 1)
    if realtime:
        assert result["latency_median_s"] < latency_bound_s
    assert result["bad"] == 0
    # Setpoints applied: +spool drives +x, then -spool back.
    assert result["enabled_before"]
    assert result["forward_m"] > result["start_m"] + 0.005
    assert result["back_m"] < result["forward_m"] - 0.005
    # Heartbeat loss: safe within its timeout (plus the loop's slack), EMCY 0x8130, 0x1029 behaviour.
    assert result["tripped_after_s"] is not None
    # Not before the timeout; after it within the loop's slack in real time, else within the client's 3 s watch.
    assert 0.3 <= result["tripped_after_s"] < (0.3 + 10 * latency_bound_s + 0.2 if realtime else 0.3 + 3.0)
    assert result["emcy_code"] == 0x8130
    assert result["valve_state"] == 127        # 0x1029:01 = 0: pre-operational, no more setpoints taken


@pytest.mark.system
@pytest.mark.netns
def test_emulator_process_over_udp_multicast(netns: NetNs) -> None:
    from tests.system.netns import UDP_CAN_SETTINGS

    _run_case(netns.popen, netns.run, "configs/emulator-udp.yaml", UDP_CAN_SETTINGS,
              period_s=1e-3, latency_bound_s=1e-3, ready_timeout_s=30, realtime=False)


@pytest.mark.system
@pytest.mark.netns
@pytest.mark.slow
@pytest.mark.realtime
def test_emulator_process_over_udp_multicast_in_real_time(netns: NetNs) -> None:
    """The same with its timing: 90 % of 900 SYNCs answered within five 1 ms periods, the median answer
    within one, the valve safe within 0.21 s after its 0.3 s heartbeat timeout (900 of 900, a median of
    0.3 ms and 0.301 s seen beside two CPU hogs; a busier machine misses the first)."""
    from tests.system.netns import UDP_CAN_SETTINGS

    _run_case(netns.popen, netns.run, "configs/emulator-udp.yaml", UDP_CAN_SETTINGS,
              period_s=1e-3, latency_bound_s=1e-3, ready_timeout_s=30)


@pytest.mark.system
@pytest.mark.vcan
def test_emulator_process_over_vcan() -> None:
    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip("no vcan0 here (run inside ../shared/tools/uml-vcan/run)")
    skip_unless_the_guest_can_run_a_loop(0.005)

    def run(argv, timeout, **kwargs):
        return subprocess.run(argv, timeout=timeout, **kwargs)

    # The UML guest is slow (one CPU, costly system calls) and no place to time anything (a CI run after the
    # suite's heavy part: 123 of 180 SYNCs answered in time, 180 of 180 on a quiet host): 5 ms cycles, and only
    # what the protocol does over SocketCAN is judged, as over udp_multicast without the real-time mark.
    _run_case(subprocess.Popen, run, "configs/emulator-vcan.yaml", {"interface": "socketcan", "channel": "vcan0"},
              period_s=5e-3, latency_bound_s=5e-3, ready_timeout_s=120, realtime=False,
              duration_s=600)   # a slow guest took over 60 s to start the client and run it (a CI trial)
