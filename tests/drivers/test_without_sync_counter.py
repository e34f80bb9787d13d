"""Catalogue devices whose TPDO ends before the SYNC-counter byte: answers matched to a SYNC by arrival."""

from __future__ import annotations

import can
import pytest

from drivers.devices import Encoder, PressureSensors, SyncProducer, ValveAmplifier
from drivers.protocol import CanProtocol
from drivers.router import FrameRouter
from plant_emulator.node_devices import TPDO_MESSAGES, PreparedFrame


@pytest.fixture
def protocol() -> CanProtocol:
    return CanProtocol()


def short_frame(protocol: CanProtocol, role: str, *values: float, timestamp: float) -> can.Message:
    """What such a device sends: the emulator's frame without its counter byte."""
    frame = PreparedFrame(protocol, TPDO_MESSAGES[role], with_counter=False)
    frame.fill(*values)
    msg = frame.stamp(99)
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data), is_extended_id=False,
                       timestamp=timestamp)


class Clock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def test_a_frame_answers_the_last_sync_sent_before_it_arrived(protocol: CanProtocol) -> None:
    clock = Clock(100.0)
    sync = SyncProducer(protocol, lambda msg: None, clock=clock)
    assert sync.counter_at(1e12) == 0                     # no SYNC yet: nothing to answer
    first = sync.send()
    clock.t = 100.001
    second = sync.send()
    assert (first, second) == (1, 2)
    assert sync.counter_at(100.001) == second and sync.counter_at(100.0015) == second
    assert sync.counter_at(100.0005) == first            # received before the second SYNC went out
    assert sync.counter_at(99.9) == 0                     # older than both: an answer to a SYNC long gone
    assert sync.counter_at(0.0) == 0                      # a bus that gives no receive time
    assert sync.counter_at(100.001 + 5.0) == 0            # a bus whose timestamps run on another clock


def test_the_short_frame_is_refused_unless_the_device_is_declared_without_counter(protocol: CanProtocol) -> None:
    encoder = Encoder(protocol)
    router = FrameRouter(protocol)
    router.attach(encoder)
    frame = short_frame(protocol, "encoder", 1234, timestamp=10.0)
    assert len(frame.data) == protocol.codec("Encoder_Position").length - 1
    assert not router.dispatch(frame) and router.health.wrong_dlc == 1 and encoder.read() is None

    sync = SyncProducer(protocol, lambda msg: None)
    counter = sync.send()
    encoder.counter_by_arrival = sync.counter_at
    router.accept_without_counter(protocol.ids.encoder)
    late = short_frame(protocol, "encoder", 1234, timestamp=sync._sent[1][0] + 1e-4)
    assert router.dispatch(late)
    assert encoder.read().counts == 1234 and encoder.fresh(counter)
    # A full frame is still taken (a device that does echo the counter), matched by arrival as well.
    full = PreparedFrame(protocol, TPDO_MESSAGES["encoder"])
    full.fill(-7)
    msg = full.stamp(counter)
    assert router.dispatch(can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data),
                                       is_extended_id=False, timestamp=late.timestamp))
    assert encoder.read().counts == -7 and encoder.fresh(counter)


def test_a_frame_from_before_this_cycles_sync_is_not_fresh(protocol: CanProtocol) -> None:
    pressures = PressureSensors(protocol)
    router = FrameRouter(protocol)
    router.attach(pressures)
    router.accept_without_counter(protocol.ids.pressures)
    clock = Clock(5.0)
    sync = SyncProducer(protocol, lambda msg: None, clock=clock)
    pressures.counter_by_arrival = sync.counter_at
    previous = sync.send()
    clock.t = 5.001
    current = sync.send()
    # The answer to the previous SYNC, received before this one went out: last cycle's, not this one's.
    router.dispatch(short_frame(protocol, "pressures", 3e5, 2e5, 6e5, timestamp=5.0004))
    reading = pressures.read()
    assert reading.pressure_a_pa == pytest.approx(3e5, abs=20) and reading.supply_pa == pytest.approx(6e5, abs=20)
    assert pressures.fresh(previous) and not pressures.fresh(current)


def test_valve_status_without_counter_and_a_frame_whose_last_byte_is_no_counter(protocol: CanProtocol) -> None:
    valve = ValveAmplifier(protocol, None, 0)
    router = FrameRouter(protocol)
    router.attach(valve)
    router.accept_without_counter(protocol.ids.valve_status[0])
    sync = SyncProducer(protocol, lambda msg: None)
    valve.counter_by_arrival = sync.counter_at
    counter = sync.send()
    router.dispatch(short_frame(protocol, "valve_a", 0x0027, 1e-4, timestamp=sync._sent[1][0] + 1e-4))
    assert valve.fresh(counter) and valve.read().spool_actual_m == pytest.approx(1e-4, abs=1e-7)
    with pytest.raises(ValueError, match="last byte is not the SyncCounter"):
        router.accept_without_counter(protocol.ids.valve_setpoint[0])


def test_the_emulated_short_frame_still_answers_sdo_reads_of_its_objects(protocol: CanProtocol) -> None:
    frame = PreparedFrame(protocol, TPDO_MESSAGES["encoder"], with_counter=False)
    frame.fill(-123456)
    assert frame.raw("Position") == -123456 and len(frame.stamp(5).data) == 4 and frame.stamp(5).dlc == 4
