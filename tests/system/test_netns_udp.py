"""Two processes exchange the rig's frames over udp_multicast inside a private netns."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

from tests.system.netns import UDP_CAN_SETTINGS, NetNs

pytestmark = [pytest.mark.system, pytest.mark.netns]

ROOT = Path(__file__).resolve().parents[2]

DEVICE_PEER = """
import json, sys, time
from controllers.types import ValveLayout
from drivers import BusPort, DeviceSide, CanProtocol, open_bus
from drivers.device_side import NmtFrame, SyncFrame
settings = json.loads(sys.argv[1])
protocol = CanProtocol(); side = DeviceSide(protocol)
port = BusPort(open_bus(settings), own_ids=protocol.device_tx_ids(ValveLayout.FIVE_PORT))
print("ready", flush=True)
deadline = time.monotonic() + 20
while time.monotonic() < deadline:
    msg = port.recv(0.5)
    frame = side.parse(msg) if msg is not None else None
    if isinstance(frame, SyncFrame):
        port.send(side.encoder_position(1000 + frame.counter, frame.counter))
        port.send(side.pressures(2e5, 3e5, 6e5, frame.counter))
    elif isinstance(frame, NmtFrame):
        break
port.close()
print(json.dumps({"own_filtered": port.health.own_filtered}), flush=True)
"""

RIG_PEER = """
import json, sys, time
from controllers.types import ValveLayout
from drivers import BusPort, Encoder, FrameRouter, NmtMaster, PressureSensors, CanProtocol, SyncProducer, open_bus
settings = json.loads(sys.argv[1])
protocol = CanProtocol()
port = BusPort(open_bus(settings), own_ids=protocol.rig_tx_ids(ValveLayout.FIVE_PORT))
router = FrameRouter(protocol, port.health)
encoder, pressures = Encoder(protocol), PressureSensors(protocol)
router.attach(encoder, pressures)
own = set(port.own_ids); seen_own = []
router.tap = lambda m: seen_own.append(m.arbitration_id) if m.arbitration_id in own else None
sync = SyncProducer(protocol, port)
answered = []
for _ in range(50):
    c = sync.send()
    router.receive_until(port, time.monotonic() + 1.0, lambda: encoder.fresh(c) and pressures.fresh(c))
    if encoder.fresh(c) and pressures.fresh(c):
        answered.append(encoder.read().counts - 1000 == c)
NmtMaster(protocol, port).stop()
time.sleep(0.2)
router.poll(port)
port.close()
h = port.health
print(json.dumps({"answered": answered, "own_filtered": h.own_filtered, "bad": h.frames_bad,
                  "seen_own": seen_own, "ok": h.frames_ok}), flush=True)
"""


def _python(code: str) -> list[str]:
    return [sys.executable, "-c", code, json.dumps(UDP_CAN_SETTINGS)]


def test_two_processes_exchange_frames_and_drop_their_own(netns: NetNs) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    device = netns.popen(_python(DEVICE_PEER), stdout=-1, stderr=-1, text=True, env=env, cwd=ROOT)
    assert device.stdout.readline().strip() == "ready", device.stderr.read()
    rig = netns.run(_python(RIG_PEER), timeout=60, env=env, cwd=ROOT)
    assert rig.returncode == 0, rig.stderr
    device_out, device_err = device.communicate(timeout=30)
    assert device.returncode == 0, device_err
    rig_result = json.loads(rig.stdout.strip().splitlines()[-1])
    device_result = json.loads(device_out.strip().splitlines()[-1])
    # Every SYNC answered with its own counter echoed; nothing lost on the loopback.
    assert len(rig_result["answered"]) >= 45 and all(rig_result["answered"])
    # udp_multicast loops every datagram back: 50 SYNC + 1 NMT came back to the rig, 2 x answers to the device.
    assert rig_result["own_filtered"] >= 51 and rig_result["seen_own"] == []
    assert device_result["own_filtered"] >= 2 * len(rig_result["answered"])
    assert rig_result["bad"] == 0
