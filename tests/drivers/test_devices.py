"""Device classes against the emulator-side API on python-can's virtual bus."""

from __future__ import annotations

import time
from collections.abc import Iterator

import can
import pytest

from controllers.types import ValveLayout
from drivers.bus import BusPort
from drivers.device_side import DeviceSide, HeartbeatFrame, NmtFrame, SetpointFrame, SyncFrame
from drivers.devices import (
    EmcyMonitor,
    Encoder,
    EStopListener,
    HeartbeatMonitor,
    HeartbeatProducer,
    NmtMaster,
    PressureSensors,
    SyncProducer,
    ValveAmplifier,
    send_estop,
)
from drivers.protocol import CanProtocol, ControlWord, NmtCommand, NmtState, NodeIds, StatusWord
from drivers.router import FrameRouter

LAYOUT = ValveLayout.TWO_THREE_PORT


class Rig:
    """The rig's side: a port that drops its own frames and a router with every device."""

    def __init__(self, protocol: CanProtocol, bus: can.BusABC) -> None:
        self.port = BusPort(bus, own_ids=protocol.rig_tx_ids(LAYOUT))
        self.router = FrameRouter(protocol, self.port.health)
        self.encoder = Encoder(protocol, zero_offset_m=0.25)
        self.pressures = PressureSensors(protocol)
        self.valves = [ValveAmplifier(protocol, self.port, i) for i in (0, 1)]
        self.sync = SyncProducer(protocol, self.port)
        self.nmt = NmtMaster(protocol, self.port)
        self.emcy = EmcyMonitor(protocol, ["encoder", "pressures", "valve_a", "valve_b"])
        self.estop = EStopListener(protocol)
        self.router.attach(self.encoder, self.pressures, *self.valves, self.emcy, self.estop)


class Emulator:
    """A minimal device side answering SYNC from fixed values (the real one is plant_emulator)."""

    def __init__(self, protocol: CanProtocol, bus: can.BusABC) -> None:
        self.side = DeviceSide(protocol)
        self.port = BusPort(bus, own_ids=protocol.device_tx_ids(LAYOUT))
        self.received: list = []
        self.position_m = 0.30

    def serve(self, timeout_s: float = 0.5) -> None:
        msg = self.port.recv(timeout_s)
        frame = self.side.parse(msg) if msg is not None else None
        self.received.append(frame)
        if isinstance(frame, SyncFrame):
            c = frame.counter
            self.port.send(self.side.encoder_position_m(self.position_m, c))
            self.port.send(self.side.pressures(1.5e5 + c, 4.0e5, 6.0e5, c))
            for valve in (0, 1):
                if self.side.due_on_sync(f"Valve{'AB'[valve]}_Status", c):
                    self.port.send(self.side.valve_status(valve, StatusWord.ENABLED, 1e-4 * (valve + 1), c))


@pytest.fixture
def pair(protocol: CanProtocol, virtual_channel: str) -> Iterator[tuple[Rig, Emulator]]:
    rig_bus = can.Bus(interface="virtual", channel=virtual_channel, receive_own_messages=True)
    emu_bus = can.Bus(interface="virtual", channel=virtual_channel, receive_own_messages=True)
    try:
        yield Rig(protocol, rig_bus), Emulator(protocol, emu_bus)
    finally:
        rig_bus.shutdown()
        emu_bus.shutdown()


def test_sync_answers_come_back_as_fresh_measurements(pair: tuple[Rig, Emulator], protocol: CanProtocol) -> None:
    rig, emu = pair
    divider = protocol.sync_divider("ValveA_Status")
    for _ in range(divider):
        c = rig.sync.send()
        emu.serve()
        done = lambda: rig.encoder.fresh(c) and rig.pressures.fresh(c)
        rig.router.receive_until(rig.port, time.monotonic() + 2.0, done)
        assert done()
    enc, press = rig.encoder.read(), rig.pressures.read()
    expected_m = round(0.30 / protocol.encoder_resolution_m) * protocol.encoder_resolution_m - 0.25
    assert enc.position_m == pytest.approx(expected_m, abs=1e-12) and enc.sync_counter == c
    assert press.pressure_a_pa == pytest.approx(1.5e5 + c, abs=10) and press.supply_pa == 6.0e5
    assert enc.timestamp_s > 0 and press.timestamp_s >= enc.timestamp_s
    # valve status on every Nth SYNC only: it answered counter `divider`
    rig.router.receive_until(rig.port, time.monotonic() + 2.0, lambda: rig.valves[1].fresh(divider))
    for i, valve in enumerate(rig.valves):
        status = valve.read()
        assert status.sync_counter == divider and status.enabled and not status.fault
        assert status.spool_actual_m == pytest.approx(1e-4 * (i + 1), abs=1e-7)
    assert rig.port.health.frames_bad == 0


def test_setpoints_reach_the_valves_with_counter_and_enable(pair: tuple[Rig, Emulator]) -> None:
    rig, emu = pair
    sent = rig.valves[0].send_setpoint(3.3e-4)
    rig.valves[1].send_setpoint(-5.0)  # beyond the DBC range: clamped, never raised
    rig.valves[1].disable()
    emu.serve(); emu.serve(); emu.serve()
    a, b, b_off = emu.received
    assert isinstance(a, SetpointFrame) and a.valve_index == 0 and a.enable
    assert a.setpoint_m == pytest.approx(sent, abs=1e-7) == pytest.approx(3.3e-4, abs=1e-7)
    assert b.valve_index == 1 and b.setpoint_m == pytest.approx(rig.valves[1].setpoint_min_m)
    assert rig.valves[1].clamped == 1
    assert not b_off.enable and b_off.setpoint_m == 0.0


def test_non_finite_setpoint_puts_the_valve_in_safe_position(pair: tuple[Rig, Emulator]) -> None:
    rig, emu = pair
    assert rig.valves[0].send_setpoint(float("nan")) == 0.0
    emu.serve()
    frame = emu.received[0]
    assert not frame.enable and frame.setpoint_m == 0.0 and not rig.valves[0].enabled


def test_nmt_commands_and_fault_reset(pair: tuple[Rig, Emulator]) -> None:
    rig, emu = pair
    rig.nmt.start()
    rig.nmt.reset_node("valve_b")
    rig.valves[0].fault_reset()
    for _ in range(3):
        emu.serve()
    start, reset, fault_reset = emu.received
    assert start == NmtFrame(NmtCommand.START, 0) and start.addresses(0x30)
    assert reset == NmtFrame(NmtCommand.RESET_NODE, 0x31) and not reset.addresses(0x30)
    assert fault_reset.control_word == ControlWord.FAULT_RESET
    with pytest.raises(ValueError):
        rig.nmt.start(300)


def test_emcy_and_estop_are_reported(pair: tuple[Rig, Emulator], protocol: CanProtocol) -> None:
    rig, emu = pair
    emu.port.send(emu.side.emcy("valve_a", 0x5000, 0x01, 0xABCDEF))
    send_estop(protocol, emu.port, source_node=0x30, reason=2)
    emu.port.send(emu.side.emcy("valve_a", 0x0000))
    rig.router.receive_until(rig.port, time.monotonic() + 2.0, lambda: rig.emcy.count == 2)
    first, reset = rig.emcy.pop_events()
    assert (first.role, first.node_id, first.error_code, first.error_register, first.manufacturer_data) == (
        "valve_a", 0x30, 0x5000, 0x01, 0xABCDEF)
    assert reset.is_reset and "valve_a" not in rig.emcy.active
    assert rig.estop.triggered and rig.estop.event.source_node == 0x30 and rig.estop.event.reason == 2


def test_rig_heartbeat_and_boot_up_reach_devices(pair: tuple[Rig, Emulator], protocol: CanProtocol) -> None:
    rig, emu = pair
    now = [100.0]
    producer = HeartbeatProducer(protocol, rig.port, clock=lambda: now[0])
    producer.boot_up()
    producer.state = NmtState.OPERATIONAL
    sent = [producer.tick()]
    now[0] += producer.period_s / 2
    sent.append(producer.tick())
    now[0] += producer.period_s / 2
    sent.append(producer.tick())
    assert sent == [True, False, True]
    for _ in range(3):
        emu.serve()
    assert [f.state for f in emu.received if isinstance(f, HeartbeatFrame)] == [0, 5, 5]
    assert all(f.role == "rig" for f in emu.received)


def test_heartbeat_monitor_reports_missing_late_and_reboot(protocol: CanProtocol) -> None:
    now = [0.0]
    monitor = HeartbeatMonitor(protocol, {"encoder": 0.25, "valve_a": 0.25}, clock=lambda: now[0])
    router = FrameRouter(protocol)
    router.attach(monitor)
    side = DeviceSide(protocol)
    assert monitor.check() == []
    now[0] = 0.1
    router.dispatch(side.heartbeat("encoder", NmtState.OPERATIONAL))
    now[0] = 0.3
    faults = {(f.role, f.kind) for f in monitor.check()}
    assert faults == {("valve_a", "missing")}
    router.dispatch(side.heartbeat("valve_a", NmtState.OPERATIONAL))
    now[0] = 0.4
    assert {(f.role, f.kind) for f in monitor.check()} == {("encoder", "late")}
    router.dispatch(side.boot_up("encoder"))
    assert {(f.role, f.kind) for f in monitor.check()} == {("encoder", "rebooted")}
    assert monitor.check() == []  # a reboot is reported once
    assert monitor.status("encoder").boot_count == 1 and monitor.status("encoder").state == NmtState.BOOT_UP


def test_heartbeat_monitor_quiet_window_hides_nothing(protocol: CanProtocol) -> None:
    """check() skips its scan while no heartbeat can have expired; a reboot or a state change still shows at once."""
    now = [0.0]
    monitor = HeartbeatMonitor(protocol, {"encoder": 0.25, "valve_a": 0.5}, clock=lambda: now[0],
                               require_operational=True)
    router = FrameRouter(protocol)
    router.attach(monitor)
    side = DeviceSide(protocol)
    router.dispatch(side.heartbeat("encoder", NmtState.OPERATIONAL))
    router.dispatch(side.heartbeat("valve_a", NmtState.OPERATIONAL))
    assert monitor.check() == []                       # quiet until 0.25 s (the encoder's timeout)
    now[0] = 0.1
    router.dispatch(side.boot_up("valve_a"))           # inside the quiet window
    assert {(f.role, f.kind) for f in monitor.check()} == {("valve_a", "rebooted")}
    router.dispatch(side.heartbeat("valve_a", NmtState.PRE_OPERATIONAL))
    assert {(f.role, f.kind) for f in monitor.check()} == {("valve_a", "not_operational")}
    router.dispatch(side.heartbeat("valve_a", NmtState.OPERATIONAL))
    assert monitor.check() == []
    now[0] = 0.2499
    assert monitor.check() == []
    now[0] = 0.2501                                    # the encoder's last heartbeat was at 0.0
    assert {(f.role, f.kind) for f in monitor.check()} == {("encoder", "late")}


def test_devices_follow_configured_node_ids(virtual_channel: str) -> None:
    protocol = CanProtocol(NodeIds(encoder=0x11, pressures=0x21, valve_a=0x41, valve_b=0x42))
    frames: list[can.Message] = []
    valve = ValveAmplifier(protocol, frames.append, 1)
    valve.send_setpoint(1e-4)
    assert frames[0].arbitration_id == 0x242
    router = FrameRouter(protocol)
    encoder = Encoder(protocol, resolution_m=5e-6, direction=-1)
    router.attach(encoder)
    assert router.dispatch(DeviceSide(protocol).encoder_position(1000, 9))
    assert encoder.read().position_m == pytest.approx(-5e-3) and router.health.frames_ok == 1
    assert not router.dispatch(CanProtocol().message("Encoder_Position", 1000, 9))  # the default id is unknown here


def test_sync_producer_periodic_sends_the_counter_sequence(protocol: CanProtocol, virtual_channel: str) -> None:
    bus = can.Bus(interface="virtual", channel=virtual_channel)
    listener = can.Bus(interface="virtual", channel=virtual_channel)
    try:
        task = SyncProducer(protocol, bus.send).start_periodic(bus, 0.002)
        counters = []
        deadline = time.monotonic() + 5.0
        while len(counters) < 5 and time.monotonic() < deadline:
            msg = listener.recv(0.5)
            if msg is not None:
                counters.append(msg.data[0])
        task.stop()
        assert counters == list(range(1, 6))
    finally:
        bus.shutdown()
        listener.shutdown()
