"""open_bus over python-can's configuration, one-line errors, own-frame filtering."""

from __future__ import annotations

import can
import pytest

from controllers.types import ValveLayout
from drivers.bus import BusOpenError, BusPort, open_bus
from drivers.protocol import CanProtocol


def test_open_virtual_bus_with_passthrough_keywords(virtual_channel: str) -> None:
    bus = open_bus({"interface": "virtual", "channel": virtual_channel, "bitrate": 1_000_000,
                    "receive_own_messages": False, "preserve_timestamps": True})
    try:
        assert isinstance(bus, can.BusABC) and bus.channel_info.endswith(virtual_channel)
    finally:
        bus.shutdown()


def test_missing_keys_come_from_python_can_environment(virtual_channel: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", virtual_channel)
    bus = open_bus({"interface": None, "channel": None})
    try:
        assert type(bus).__name__ == "VirtualBus" and virtual_channel in bus.channel_info
    finally:
        bus.shutdown()


@pytest.mark.parametrize("settings, words", [
    ({"interface": "no_such_interface", "channel": "x"}, ["no_such_interface", "x"]),
    ({"interface": "socketcan", "channel": "nocan7"}, ["socketcan", "nocan7"]),
    ({"interface": "virtual", "channel": "c", "bustype": "virtual"}, ["can.interface"]),
])
def test_bus_that_cannot_open_gives_one_line(settings: dict, words: list[str]) -> None:
    with pytest.raises(BusOpenError) as info:
        open_bus(settings)
    text = str(info.value)
    assert "\n" not in text and all(w in text for w in words)
    assert isinstance(info.value, ValueError)


def test_no_interface_anywhere_says_how_to_configure(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.canrc
    monkeypatch.setattr(can, "rc", {})
    if __import__("os").path.exists("/etc/can.conf"):
        pytest.skip("/etc/can.conf configures python-can on this machine")
    with pytest.raises(BusOpenError, match="no interface configured"):
        open_bus({})


def test_port_drops_own_frames_by_id_and_by_is_rx(protocol: CanProtocol, virtual_channel: str) -> None:
    layout = ValveLayout.FIVE_PORT
    rig_bus = can.Bus(interface="virtual", channel=virtual_channel, receive_own_messages=True)
    device_bus = can.Bus(interface="virtual", channel=virtual_channel)
    try:
        port = BusPort(rig_bus, own_ids=protocol.rig_tx_ids(layout))
        sync = can.Message(arbitration_id=protocol.ids.sync, data=b"\x01", is_extended_id=False)
        port.send(sync)  # echoed with is_rx=False
        device_bus.send(sync)  # someone else using our id: an echo as far as the filter can tell
        answer = protocol.message("Encoder_Position", 5, 1)
        device_bus.send(answer)
        got = port.recv(1.0)
        assert got is not None and got.arbitration_id == protocol.ids.encoder
        assert port.recv(0.0) is None
        assert port.health.own_filtered == 2
    finally:
        rig_bus.shutdown()
        device_bus.shutdown()


def test_port_counts_send_errors_instead_of_raising(protocol: CanProtocol, virtual_channel: str) -> None:
    bus = can.Bus(interface="virtual", channel=virtual_channel)
    port = BusPort(bus)
    bus.shutdown()
    assert not port.send(protocol.message("SYNC", 1))
    assert port.health.send_errors == 1 and port.health.last_error
