"""Bad frames are counted per kind with the last offending id, never raised."""

from __future__ import annotations

import can

from drivers.device_side import DeviceSide
from drivers.devices import Encoder, PressureSensors
from drivers.protocol import CanProtocol
from drivers.router import FrameRouter


def _router(protocol: CanProtocol) -> tuple[FrameRouter, Encoder, PressureSensors]:
    router = FrameRouter(protocol)
    encoder, pressures = Encoder(protocol), PressureSensors(protocol)
    router.attach(encoder, pressures)
    return router, encoder, pressures


def test_good_frame_reaches_its_device(protocol: CanProtocol) -> None:
    router, encoder, pressures = _router(protocol)
    msg = DeviceSide(protocol).pressures(2.0e5, 3.0e5, 6.0e5, sync_counter=7)
    msg.timestamp = 12.5
    assert router.dispatch(msg)
    m = pressures.read()
    assert (m.pressure_a_pa, m.pressure_b_pa, m.supply_pa) == (2.0e5, 3.0e5, 6.0e5)
    assert m.timestamp_s == 12.5 and m.sync_counter == 7 and pressures.fresh(7) and not pressures.fresh(8)
    assert encoder.read() is None
    assert router.health.frames_ok == 1 and router.health.frames_bad == 0


def test_unknown_id_and_extended_id_are_counted(protocol: CanProtocol) -> None:
    router, _, _ = _router(protocol)
    assert not router.dispatch(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
    encoder_id = protocol.ids.encoder
    assert not router.dispatch(can.Message(arbitration_id=encoder_id, data=bytes(4), is_extended_id=True))
    assert router.health.unknown_id == 2 and router.health.last_unknown_id == encoder_id


def test_wrong_dlc_is_counted_and_not_delivered(protocol: CanProtocol) -> None:
    router, encoder, _ = _router(protocol)
    for data in (bytes(3), bytes(8), b""):
        assert not router.dispatch(can.Message(arbitration_id=protocol.ids.encoder, data=data, is_extended_id=False))
    assert router.health.wrong_dlc == 3 and router.health.last_wrong_dlc_id == protocol.ids.encoder
    assert encoder.read() is None


def test_out_of_range_is_counted_with_signal_and_not_delivered(protocol: CanProtocol) -> None:
    router, _, pressures = _router(protocol)
    # 0xFFFF in PressureB: a sensor fault pattern beyond the DBC's maximum.
    data = bytearray(DeviceSide(protocol).pressures(2e5, 2e5, 6e5, 3).data)
    data[2:4] = b"\xff\xff"
    assert not router.dispatch(can.Message(arbitration_id=protocol.ids.pressures, data=data, is_extended_id=False))
    health = router.health
    assert health.out_of_range == 1 and health.last_out_of_range_id == protocol.ids.pressures
    assert health.last_out_of_range_signal == "Pressures.PressureB"
    assert pressures.read() is None


def test_error_and_remote_frames_are_counted(protocol: CanProtocol) -> None:
    router, _, _ = _router(protocol)
    assert not router.dispatch(can.Message(is_error_frame=True, arbitration_id=0x20000004, data=bytes(8)))
    assert not router.dispatch(can.Message(arbitration_id=protocol.ids.encoder, is_remote_frame=True,
                                           dlc=4, is_extended_id=False))
    assert router.health.error_frames == 1 and router.health.remote_frames == 1
    assert "ok=0" in router.health.summary()


def test_known_but_unsubscribed_frame_is_checked_then_ignored(protocol: CanProtocol) -> None:
    router, _, _ = _router(protocol)
    assert router.dispatch(DeviceSide(protocol).heartbeat("valve_b", 5))
    assert not router.dispatch(can.Message(arbitration_id=protocol.ids.heartbeat["valve_b"], data=b"\x05\x00",
                                           is_extended_id=False))
    assert router.health.frames_ok == 1 and router.health.wrong_dlc == 1


def test_tap_sees_every_frame(protocol: CanProtocol) -> None:
    router, _, _ = _router(protocol)
    seen: list[can.Message] = []
    router.tap = seen.append
    frames = [can.Message(arbitration_id=0x555, data=b"", is_extended_id=False),
              DeviceSide(protocol).encoder_position(10, 1)]
    for f in frames:
        router.dispatch(f)
    assert seen == frames
