"""Each role of the emulator's node alone: NMT slave, heartbeat producer/consumer, EMCY producer,
object dictionary + SDO server, model time, the prepared TPDO, the valve amplifier's watchdogs."""

from __future__ import annotations

import can
import pytest
from canopen.sdo import SdoAbortedError

from controllers.types import CylinderParams
from drivers.device_side import DeviceSide
from drivers.eds import eds_path, load_od
from drivers.protocol import CanProtocol, NmtCommand, NmtState
from plant_emulator import Plant, PlantParams, PlantState
from plant_emulator.node_devices import DeviceSettings, PreparedFrame, TpdoSchedule, ValveDevice
from plant_emulator.node_emcy import EMCY_ERROR_RESET, EmcyProducer
from plant_emulator.node_heartbeat import HeartbeatConsumer, HeartbeatProducer
from plant_emulator.node_nmt import NmtReset, NmtSlave
from plant_emulator.node_sdo import DeviceDictionary, SdoEndpoint
from plant_emulator.node_time import ModelTime


# -- NMT ------------------------------------------------------------------------------------
def test_nmt_slave_states_and_resets() -> None:
    nmt = NmtSlave(0x30)
    nmt.boot()
    assert nmt.state is NmtState.PRE_OPERATIONAL and nmt.addressed(0) and nmt.addressed(0x30) and not nmt.addressed(5)
    assert nmt.command(NmtCommand.START) is NmtReset.NONE and nmt.operational
    assert nmt.command(NmtCommand.STOP) is NmtReset.NONE and nmt.stopped
    assert nmt.command(NmtCommand.RESET_NODE) is NmtReset.NODE
    assert nmt.command(NmtCommand.RESET_COMMUNICATION) is NmtReset.COMMUNICATION
    self_starting = NmtSlave(1, self_starting=True)
    self_starting.boot()
    assert self_starting.operational


@pytest.mark.parametrize(("behaviour", "after"), [(0, NmtState.PRE_OPERATIONAL), (1, NmtState.OPERATIONAL),
                                                  (2, NmtState.STOPPED)])
def test_communication_error_follows_0x1029(behaviour: int, after: NmtState) -> None:
    nmt = NmtSlave(1)
    nmt.command(NmtCommand.START)
    nmt.communication_error(behaviour)
    assert nmt.state is after


# -- heartbeats --------------------------------------------------------------------------------
def test_heartbeat_producer_keeps_an_absolute_schedule_and_restarts_after_a_stall() -> None:
    beat = HeartbeatProducer(0.1)
    beat.restart(10.0)
    assert not beat.due(10.05) and beat.due(10.1) and not beat.due(10.15) and beat.due(10.2)
    assert beat.due(11.0) and not beat.due(11.05) and beat.due(11.1)     # one after the stall, then from there
    beat.set_period(0.0)
    assert not beat.due(100.0)
    beat.set_period(0.5)
    assert beat.due(100.0) and not beat.due(100.4) and beat.due(100.5)


def test_heartbeat_consumer_needs_a_valid_state_and_reports_a_loss_once() -> None:
    consumer = HeartbeatConsumer.from_entry((0x01 << 16) | 300)
    assert consumer.node_id == 1 and consumer.timeout_s == pytest.approx(0.3) and consumer.entry == 0x1012C
    assert not consumer.expired(100.0)                            # not armed before the first heartbeat
    assert not consumer.heard(b"\x42", 0.0) and not consumer.heard(b"\x05\x00", 0.0)   # no NMT state: not alive
    assert consumer.heard(b"\x05", 1.0)
    assert not consumer.expired(1.29) and consumer.expired(1.31) and not consumer.expired(5.0)
    consumer.heard(b"\x7f", 6.0)
    assert consumer.expired(6.4)
    consumer.configure(0)
    consumer.heard(b"\x05", 0.0)
    assert not consumer.expired(100.0)                            # time 0: disabled


# -- EMCY -------------------------------------------------------------------------------------------
def test_emcy_producer_sets_the_error_register_and_sends_one_reset() -> None:
    sent: list[tuple[int, int]] = []
    emcy = EmcyProducer(lambda code, register: (code, register), sent.append)
    emcy.clear()
    assert sent == []                                             # nothing active: no reset
    emcy.signal(0x8250)
    assert sent == [(0x8250, 0x11)] and emcy.error_register == 0x11
    emcy.clear()
    emcy.clear()
    assert sent[-1] == (EMCY_ERROR_RESET, 0) and len(sent) == 2 and emcy.error_register == 0


# -- object dictionary and SDO server ---------------------------------------------------------------
def sdo_request(command: int, index: int, sub: int, data: bytes = b"") -> bytes:
    return bytes((command,)) + index.to_bytes(2, "little") + bytes((sub,)) + data.ljust(4, b"\x00")


@pytest.fixture
def endpoint() -> tuple[SdoEndpoint, list[tuple[int, bytes]]]:
    dictionary = DeviceDictionary(load_od(eds_path("valve_a"), 0x30))
    sent: list[tuple[int, bytes]] = []
    return SdoEndpoint(0x30, dictionary, lambda can_id, data: sent.append((can_id, data))), sent


def abort_code(reply: bytes) -> int | None:
    return int.from_bytes(reply[4:8], "little") if reply[0] == 0x80 else None


def test_sdo_expedited_read_write_and_abort_codes(endpoint) -> None:
    sdo, sent = endpoint
    sdo.handle(sdo_request(0x40, 0x1000, 0))                      # upload device type
    can_id, reply = sent[-1]
    assert can_id == 0x5B0 and reply[0] == 0x43 and int.from_bytes(reply[4:8], "little") == 0x198
    sdo.handle(sdo_request(0x2B, 0x1017, 0, (250).to_bytes(2, "little")))   # download 2 bytes
    assert sent[-1][1][0] == 0x60 and sdo.dictionary.value(0x1017) == 250
    cases = {
        0x06020000: sdo_request(0x40, 0x5555, 0),                          # unknown object
        0x06090011: sdo_request(0x40, 0x1018, 7),                          # unknown subindex
        0x06010002: sdo_request(0x23, 0x1000, 0, b"\x01\x00\x00\x00"),     # read-only
        0x06070012: sdo_request(0x23, 0x1017, 0, b"\x01\x00\x00\x00"),     # 4 bytes into UNSIGNED16
        0x06070013: sdo_request(0x2F, 0x1017, 0, b"\x01"),                 # 1 byte into UNSIGNED16
        0x06090031: sdo_request(0x2F, 0x1029, 1, b"\x03"),                 # 0x1029:01 runs 0..2
    }
    for code, request in cases.items():
        sdo.handle(request)
        assert abort_code(sent[-1][1]) == code, hex(code)
    assert not sdo.handle(b"\x40\x00\x10")                                 # DLC 3: no SDO request, no answer


def test_sdo_segmented_upload_of_the_device_name(endpoint) -> None:
    sdo, sent = endpoint
    sdo.handle(sdo_request(0x40, 0x1008, 0))
    size = int.from_bytes(sent[-1][1][4:8], "little")
    assert sent[-1][1][0] == 0x41 and size > 4
    text, toggle = b"", 0
    while len(text) < size:
        sdo.handle(bytes((0x60 | toggle,)) + bytes(7))
        reply = sent[-1][1]
        unused = (reply[0] >> 1) & 0x7
        text += reply[1:8 - unused]
        toggle ^= 0x10
    assert text.decode() == "Proportional valve amplifier CiA 408 (emulated)"


def test_write_hooks_may_refuse_and_reset_restores_power_on_values() -> None:
    dictionary = DeviceDictionary(load_od(eds_path("encoder"), 0x10))
    seen = []

    def hook(value: int) -> None:
        if value > 1000:
            raise SdoAbortedError(0x06090030)
        seen.append(value)

    dictionary.on_write(0x1017, 0, hook)
    dictionary.set_value(0x1017, 0, 100)
    dictionary.freeze_power_on()
    dictionary.set_data(0x1017, 0, (200).to_bytes(2, "little"))
    with pytest.raises(SdoAbortedError):
        dictionary.set_data(0x1017, 0, (2000).to_bytes(2, "little"))
    assert dictionary.value(0x1017) == 200
    dictionary.restore()
    assert dictionary.value(0x1017) == 100 and seen == [200, 100]


# -- model time --------------------------------------------------------------------------------------------
def plant() -> Plant:
    return Plant(PlantParams(cylinder=CylinderParams()), PlantState(x1=0.0, x2=0.0, x3=4e5, x4=4e5))


def test_model_time_rests_until_started_then_follows_the_wall_clock() -> None:
    time = ModelTime(plant(), 1e-3, lockstep=False)
    assert not time.catch_up(5.0, (0.0,)) and time.plant.t_s == 0.0
    time.start(5.0)
    assert time.catch_up(5.25, (0.0,)) and time.plant.t_s == pytest.approx(0.25)
    assert time.advance_for_next_sync(0.25, (0.0,)) and time.plant.t_s == pytest.approx(0.251)
    assert not time.catch_up(5.2505, (0.0,))                       # already ahead (prepared): no step back


def test_lockstep_model_time_first_sync_samples_zero_then_one_period_each() -> None:
    time = ModelTime(plant(), 2e-3, lockstep=True)
    assert not time.step_for_sync((0.0,))                          # not started: nothing
    time.start(0.0)
    assert not time.step_for_sync((0.0,)) and time.plant.t_s == 0.0
    assert time.step_for_sync((0.0,)) and time.plant.t_s == pytest.approx(2e-3)
    assert not time.catch_up(99.0, (0.0,))                         # the wall clock means nothing here


# -- TPDO ----------------------------------------------------------------------------------------------------
def test_tpdo_schedule_with_and_without_counter() -> None:
    every10 = TpdoSchedule(10)
    assert [c for c in range(1, 41) if every10.due(c)] == [10, 20, 30, 40]
    assert [k for k in range(25) if every10.due(0)] == [9, 19]      # no counter byte: it counts SYNCs itself
    assert all(TpdoSchedule(1).due(c) for c in (0, 1, 7))


def test_prepared_frame_stamps_the_counter_in_place() -> None:
    protocol = CanProtocol()
    frame = PreparedFrame(protocol, "Encoder_Position")
    frame.fill(-12345)
    msg = frame.stamp(17)
    assert frame.stamp(18) is msg                                   # the same object: no allocation per SYNC
    assert protocol.codec("Encoder_Position").decode(msg.data) == (-12345, 18)
    assert frame.raw("Position") == -12345


# -- the valve amplifier ---------------------------------------------------------------------------------------
@pytest.fixture
def valve() -> tuple[ValveDevice, list[can.Message]]:
    protocol = CanProtocol()
    sent: list[can.Message] = []
    device = ValveDevice("valve_a", 0x30, protocol, DeviceSide(protocol), load_od(eds_path("valve_a"), 0x30),
                         DeviceSettings(rpdo_deadline_s=0.01), sent.append, index=0, max_spool_m=1e-3)
    device.boot(0.0)
    device.nmt.command(NmtCommand.START)
    return device, sent


def rpdo(word: int, raw_setpoint: int) -> bytes:
    return word.to_bytes(2, "little") + raw_setpoint.to_bytes(2, "little", signed=True)


def emcy_codes(sent: list[can.Message]) -> list[int]:
    return [int.from_bytes(m.data[:2], "little") for m in sent if m.arbitration_id == 0xB0]


def test_rpdo_deadline_sends_the_valve_safe_with_emcy_0x8250(valve) -> None:
    device, sent = valve
    assert device.on_rpdo(rpdo(1, 5000), 1.000) and device.command_m == pytest.approx(5e-4)
    assert not device.check_deadline(1.0099)                        # within the deadline: fine
    assert device.check_deadline(1.0101)
    assert device.command_m == 0.0 and device.safe_reason == "rpdo_deadline" and emcy_codes(sent) == [0x8250]
    assert device.status_word() & 0x06 == 0x06                      # fault + safe position
    assert not device.check_deadline(5.0)                           # one EMCY, not one per check
    device.on_rpdo(rpdo(1, 5000), 6.0)
    assert device.command_m == 0.0                                  # latched: enable alone does not reopen it
    device.on_rpdo(rpdo(3, 5000), 6.001)                            # fault reset + enable
    assert device.command_m == pytest.approx(5e-4) and emcy_codes(sent)[-1] == 0


def test_a_disabled_valve_has_no_deadline(valve) -> None:
    device, sent = valve
    device.on_rpdo(rpdo(0, 0), 1.0)
    assert not device.check_deadline(10.0) and emcy_codes(sent) == []


def test_wrong_length_and_out_of_range_setpoints(valve) -> None:
    device, sent = valve
    device.on_rpdo(rpdo(1, 5000), 0.0)
    assert not device.on_rpdo(rpdo(1, 5000)[:3], 0.001) and emcy_codes(sent) == [0x8210]
    assert not device.on_rpdo(rpdo(1, 5000) + b"\x00", 0.002) and emcy_codes(sent)[-1] == 0x8220
    assert device.command_m == pytest.approx(5e-4)                  # not applied, the last one holds
    device.on_rpdo(rpdo(1, 20000), 0.003)                           # 2 mm: beyond the 1 mm stroke -> clamped
    assert device.command_m == pytest.approx(1e-3) and device.status_word() & 0x08
    assert not device.on_rpdo(rpdo(1, 32000), 0.004)                # 3.2 mm: outside the signal's +-3 mm
    assert device.command_m == 0.0 and device.safe_reason == "setpoint_range" and emcy_codes(sent)[-1] == 0x8200


def test_heartbeat_loss_is_safe_emcy_and_the_0x1029_state(valve) -> None:
    device, sent = valve
    device.consumer.heard(b"\x05", 0.0)
    device.on_rpdo(rpdo(1, 5000), 0.0)
    assert device.check_consumer(0.31)
    assert device.safe_reason == "heartbeat" and emcy_codes(sent) == [0x8130]
    assert device.nmt.state is NmtState.PRE_OPERATIONAL


def test_sdo_configures_the_valve(valve) -> None:
    device, _ = valve
    d = device.dictionary
    d.set_data(0x1400, 5, (25).to_bytes(2, "little"), check_writable=True)
    assert device.deadline_s == pytest.approx(0.025)
    d.set_data(0x1016, 1, ((0x01 << 16) | 500).to_bytes(4, "little"), check_writable=True)
    assert device.consumer.timeout_s == pytest.approx(0.5)
    with pytest.raises(SdoAbortedError):                            # it watches the rig (node 1) or nothing
        d.set_data(0x1016, 1, ((0x07 << 16) | 500).to_bytes(4, "little"), check_writable=True)
    d.set_data(0x1800, 2, b"\x01", check_writable=True)
    assert device.schedule.every == 1
