"""Node-id rebasing, schedules and the bus-load count."""

from __future__ import annotations

import random

import pytest

from controllers.types import ValveLayout
from drivers.protocol import (
    CanProtocol,
    NodeIds,
    bus_load,
    frame_bits_worst_case,
    layout_bus_load,
    next_sync_counter,
)


def test_default_ids_are_the_dbc_ids(protocol: CanProtocol) -> None:
    for message in protocol.database.messages:
        assert protocol.frame_id[message.name] == message.frame_id


def test_rebasing_keeps_function_code_and_takes_configured_node() -> None:
    nodes = NodeIds(rig=0x02, encoder=0x05, pressures=0x06, valve_a=0x07, valve_b=0x08)
    p = CanProtocol(nodes)
    assert p.ids.sync == 0x080 and p.ids.nmt == 0x000 and p.ids.estop == 0x001
    assert p.ids.encoder == 0x180 + 0x05
    assert p.ids.pressures == 0x180 + 0x06
    assert p.ids.valve_status == (0x180 + 0x07, 0x180 + 0x08)
    assert p.ids.valve_setpoint == (0x200 + 0x07, 0x200 + 0x08)
    assert p.ids.heartbeat["rig"] == 0x702 and p.ids.heartbeat["valve_b"] == 0x708
    assert p.ids.emcy["encoder"] == 0x085
    assert p.codec_for_id(0x185).name == "Encoder_Position"


@pytest.mark.parametrize("kwargs, match", [
    ({"encoder": 0}, "1..127"),
    ({"encoder": 200}, "1..127"),
    ({"encoder": 0x20}, "both"),
])
def test_bad_node_ids_are_one_line_errors(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        NodeIds(**kwargs)


def test_sync_dividers_from_dbc_and_overrides(protocol: CanProtocol) -> None:
    assert protocol.sync_divider("Encoder_Position") == 1
    assert protocol.sync_divider("Heartbeat_Encoder") is None
    status_n = protocol.sync_divider("ValveA_Status")
    assert [c for c in range(1, 241) if protocol.due_on_sync("ValveA_Status", c)] == list(range(status_n, 241, status_n))
    every = CanProtocol(sync_dividers={"ValveA_Status": 1})
    assert all(every.due_on_sync("ValveA_Status", c) for c in range(1, 241))
    with pytest.raises(ValueError, match="not a synchronous"):
        CanProtocol(sync_dividers={"Heartbeat_Encoder": 2})


def test_sync_counter_runs_1_to_240() -> None:
    seen, c = [], 0
    for _ in range(481):
        c = next_sync_counter(c)
        seen.append(c)
    assert seen[:240] == list(range(1, 241)) and seen[240] == 1 and seen[480] == 1


def _crc15(bits: list[int]) -> list[int]:
    crc = 0
    for bit in bits:
        feedback = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= 0x4599
    return [(crc >> i) & 1 for i in range(14, -1, -1)]


def _actual_frame_bits(frame_id: int, data: bytes) -> int:
    """Bits of one real frame on the wire, stuffed exactly as a controller does it."""
    bits = [0] + [(frame_id >> i) & 1 for i in range(10, -1, -1)] + [0, 0, 0]
    bits += [(len(data) >> i) & 1 for i in range(3, -1, -1)]
    bits += [(byte >> i) & 1 for byte in data for i in range(7, -1, -1)]
    bits += _crc15(bits)
    stuffed, run, last = 0, 0, None
    for bit in bits:
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5:
            stuffed += 1
            last, run = 1 - bit, 1  # the stuff bit starts a new run
    return len(bits) + stuffed + 1 + 2 + 7 + 3  # CRC delimiter, ACK, EOF, intermission


@pytest.mark.parametrize("n", range(9))
def test_worst_case_bound_covers_real_stuffing(n: int) -> None:
    rng = random.Random(n)
    bound = frame_bits_worst_case(n)
    patterns = [bytes(n), bytes([0xFF] * n), bytes([0x0F] * n), bytes([0xF0] * n), bytes([0x78] * n)]
    patterns += [bytes(rng.getrandbits(8) for _ in range(n)) for _ in range(300)]
    worst = 0
    for frame_id in (0x000, 0x001, 0x080, 0x190, 0x7FF, 0x700, 0x0F0):
        for data in patterns:
            worst = max(worst, _actual_frame_bits(frame_id, data))
    assert 47 + 8 * n < worst <= bound  # stuffing happens, and never beyond the bound


def test_bus_load_scales_with_frames_and_period() -> None:
    one = bus_load([(8, 1.0)], bitrate=1_000_000, period=1e-3)
    assert one == pytest.approx(frame_bits_worst_case(8) / 1000)
    assert bus_load([(8, 2.0)], 1_000_000, 1e-3) == pytest.approx(2 * one)
    assert bus_load([(8, 1.0)], 500_000, 1e-3) == pytest.approx(2 * one)
    with pytest.raises(ValueError):
        bus_load([(9, 1.0)], 1_000_000, 1e-3)


def test_both_layouts_stay_near_half_the_bus_at_1khz(protocol: CanProtocol) -> None:
    five = layout_bus_load(protocol, ValveLayout.FIVE_PORT, 1e-3)
    two = layout_bus_load(protocol, ValveLayout.TWO_THREE_PORT, 1e-3)
    # Worst-case stuffing. The CiA mappings (32-bit 0x6004, 16-bit control and status words)
    # put the two-valve rig at 50.9 %: "near or under 50 %" (DESIGN.md), the one-valve rig at 40 %.
    assert 0 < five <= 0.45 and five < two <= 0.51
    names = {f.name for f in protocol.cycle_frames(ValveLayout.FIVE_PORT, 1e-3)}
    assert "ValveB_Setpoint" not in names and {"SYNC", "Encoder_Position", "Pressures", "ValveA_Setpoint"} <= names


def test_own_id_sets_split_rig_and_devices(protocol: CanProtocol) -> None:
    layout = ValveLayout.TWO_THREE_PORT
    rig, devices = protocol.rig_tx_ids(layout), protocol.device_tx_ids(layout)
    assert not rig & devices
    assert protocol.ids.sync in rig and protocol.ids.encoder in devices
    assert protocol.ids.estop not in rig | devices
