"""Listening for another master before sending anything (drivers.other_master), on python-can's virtual bus."""

from __future__ import annotations

import itertools
import threading
import time

import can
import pytest

from drivers.other_master import MasterTraffic, listen_for_master, master_frame_names
from drivers.protocol import CanProtocol, NodeIds

_channels = itertools.count()
PROTOCOL = CanProtocol(NodeIds())


def frame(frame_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)


class Sender:
    """Another node sending `frames` in turn every period_s until stopped (a thread of its own)."""

    def __init__(self, channel: str, frames: list[can.Message], period_s: float) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(frames, period_s), daemon=True)
        self._thread.start()

    def _run(self, frames: list[can.Message], period_s: float) -> None:
        for msg in itertools.cycle(frames):
            if self._stop.wait(period_s):
                return
            self.bus.send(msg)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.bus.shutdown()


@pytest.fixture
def channel() -> str:
    return f"other-master-{next(_channels)}"


def test_the_master_ids_are_sync_nmt_its_own_heartbeat_and_sdo_requests_to_its_devices() -> None:
    names = master_frame_names(PROTOCOL, [0x10, 0x20])
    assert set(names) == {0x080, 0x000, 0x700 + NodeIds().rig, 0x610, 0x620}
    assert "SYNC" in names[0x080] and "own id" in names[0x700 + NodeIds().rig]


def test_a_running_master_is_named_with_its_ids_and_rates(channel: str) -> None:
    listener = can.Bus(interface="virtual", channel=channel)
    watcher = can.Bus(interface="virtual", channel=channel)   # sees whatever the listener sends
    rig_heartbeat = PROTOCOL.ids.heartbeat["rig"]
    sender = Sender(channel, [frame(0x080, b"\x01"), frame(0x080, b"\x02"), frame(rig_heartbeat, b"\x05")], 2e-3)
    try:
        line = listen_for_master(listener, master_frame_names(PROTOCOL), 0.3)
    finally:
        sender.stop()
    assert line is not None and line.startswith("another master is on the bus")
    assert "SYNC (0x080)" in line and f"({rig_heartbeat:#05x})" in line and "Hz" in line
    assert "nothing was sent" in line
    ours = []
    while (msg := watcher.recv(0.0)) is not None:
        if msg.arbitration_id not in (0x080, rig_heartbeat):
            ours.append(msg)
    assert ours == []
    for bus in (listener, watcher):
        bus.shutdown()


def test_a_quiet_bus_or_only_devices_talking_is_no_master(channel: str) -> None:
    listener = can.Bus(interface="virtual", channel=channel)
    sender = Sender(channel, [frame(0x190, bytes(5)), frame(0x710, b"\x05"), frame(0x590, bytes(8))], 2e-3)
    try:
        started = time.monotonic()
        assert listen_for_master(listener, master_frame_names(PROTOCOL, [0x10]), 0.15) is None
        assert time.monotonic() - started >= 0.15     # the whole window, and back
    finally:
        sender.stop()
        listener.shutdown()


def test_the_line_says_once_for_a_single_frame_and_counts_each_id() -> None:
    traffic = MasterTraffic(master_frame_names(PROTOCOL, [0x10]))
    traffic.add(frame(0x000, b"\x01\x00"), 1.0)
    for k in range(11):
        traffic.add(frame(0x080), 2.0 + k * 0.001)
    traffic.add(frame(0x190, bytes(5)), 2.5)                        # a device's TPDO: not watched
    traffic.add(can.Message(arbitration_id=0x080, is_extended_id=True), 2.6)   # an extended id: not ours
    line = traffic.describe(0.2)
    assert "NMT command (0x000) x1, once" in line
    assert "SYNC (0x080) x11, 1000 Hz" in line
    assert "0x190" not in line
    assert MasterTraffic(master_frame_names(PROTOCOL)).describe(0.2) is None
