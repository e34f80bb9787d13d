"""The schema text and the hand-packed CDR agree, checked with mcap_ros2's own decoder."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from mcap_ros2._dynamic import generate_dynamic

from logs import schema
from logs.record import CycleRecord, LoopStats
from tests.logs.synthetic import make_events, make_frames, make_record, make_stats, same_value


def _decoder(name: str, text: str):
    return generate_dynamic(name, text)[name]


def test_cycle_schema_lists_every_dataclass_field_in_order():
    assert schema.CYCLE_FIELD_NAMES == tuple(f.name for f in dataclasses.fields(CycleRecord))
    assert [line.split()[1] for line in schema.CYCLE_SCHEMA_TEXT.splitlines()] == list(schema.CYCLE_FIELD_NAMES)


def test_every_cycle_field_decodes_back_equal_with_mcap_ros2():
    rng = np.random.default_rng(1)
    decode = _decoder(schema.CYCLE_SCHEMA_NAME, schema.CYCLE_SCHEMA_TEXT)
    for i in range(20):
        record = make_record(i, rng)
        decoded = decode(schema.pack_cycle(record))
        for name in schema.CYCLE_FIELD_NAMES:
            assert same_value(getattr(decoded, name), getattr(record, name)), name


def test_numpy_dtype_matches_packer_and_schema_text():
    rng = np.random.default_rng(2)
    records = [make_record(i, rng) for i in range(10)]
    table = np.frombuffer(b"".join(schema.pack_cycle(r) for r in records), dtype=schema.CYCLE_DTYPE)
    from_text = np.frombuffer(
        b"".join(schema.pack_cycle(r) for r in records), dtype=schema.dtype_from_schema_text(schema.CYCLE_SCHEMA_TEXT)
    )
    for name in schema.CYCLE_FIELD_NAMES:
        expected = [getattr(r, name) for r in records]
        np.testing.assert_array_equal(table[name], np.array(expected, dtype=table.dtype[name]))
        np.testing.assert_array_equal(from_text[name], table[name])


def test_unpack_cycle_roundtrip():
    record = make_record(7, np.random.default_rng(3))
    back = schema.unpack_cycle(schema.pack_cycle(record))
    for name in schema.CYCLE_FIELD_NAMES:
        assert same_value(getattr(back, name), getattr(record, name)), name


@pytest.mark.parametrize("cycle", range(8))
def test_can_frames_decode_with_mcap_ros2(cycle):
    frames = make_frames(cycle + 1, np.random.default_rng(cycle)) + make_frames(cycle + 3, np.random.default_rng(cycle))
    payload = schema.pack_can(0.25, cycle, frames)
    decoded = _decoder(schema.CAN_SCHEMA_NAME, schema.CAN_SCHEMA_TEXT)(payload)
    assert decoded.t_s == 0.25 and decoded.cycle == cycle
    assert list(decoded.timestamp_s) == [f.timestamp_s for f in frames]
    assert list(decoded.arbitration_id) == [f.arbitration_id for f in frames]
    assert list(decoded.dlc) == [len(f.data) for f in frames]
    assert bytes(decoded.data) == b"".join(f.data for f in frames)
    flags = list(decoded.flags)
    assert [bool(x & schema.FLAG_EXTENDED) for x in flags] == [f.is_extended_id for f in frames]
    assert [bool(x & schema.FLAG_ERROR) for x in flags] == [f.is_error_frame for f in frames]
    assert [bool(x & schema.FLAG_RX) for x in flags] == [f.is_rx for f in frames]
    assert schema.unpack_can(payload) == (0.25, cycle, frames)


def test_many_can_payloads_decode_together_as_mcap_ros2_decodes_each():
    rng = np.random.default_rng(9)
    cycles = [make_frames(rng.integers(0, 4), rng) * int(rng.integers(0, 5)) for _ in range(60)]   # 0 to 12 frames
    payloads = [schema.pack_can(i * 1e-3, i, frames) for i, frames in enumerate(cycles)]
    decode = _decoder(schema.CAN_SCHEMA_NAME, schema.CAN_SCHEMA_TEXT)
    each = [decode(p) for p in payloads]
    columns = schema.unpack_can_payloads(payloads)
    assert columns.cycle.tolist() == [d.cycle for d in each for _ in d.dlc] and len(columns.cycle) > 100
    assert columns.t_s.tolist() == [d.t_s for d in each for _ in d.dlc]
    for name in ("timestamp_s", "arbitration_id", "flags", "dlc"):
        assert getattr(columns, name).tolist() == [x for d in each for x in getattr(d, name)], name
    assert columns.data.tobytes() == b"".join(bytes(d.data) for d in each)


def test_a_short_can_payload_is_refused():
    frames = make_frames(3, np.random.default_rng(4)) * 3
    good = schema.pack_can(0.5, 1, frames)
    data_and_its_length = 4 + sum(len(f.data) for f in frames)
    for payload, why in [(good[:20], "shorter than its header"),
                         (good[: len(good) - data_and_its_length - 1], "shorter than the frames it counts"),
                         (good[:20] + (10**6).to_bytes(4, "little") + good[24:], "counts more frames than it holds")]:
        with pytest.raises(ValueError, match=why):
            schema.unpack_can_payloads([good, payload])
    assert len(schema.unpack_can_payloads([]).dlc) == 0


def test_event_and_stats_decode_with_mcap_ros2():
    decode_event = _decoder(schema.EVENT_SCHEMA_NAME, schema.EVENT_SCHEMA_TEXT)
    for event in make_events():
        decoded = decode_event(schema.pack_event(event))
        assert (decoded.t_s, decoded.level, decoded.kind, decoded.message) == (event.t_s, int(event.level), event.kind, event.message)
        assert schema.unpack_event(schema.pack_event(event)) == event
    stats = make_stats(1.0, 1000)
    decoded = _decoder(schema.STATS_SCHEMA_NAME, schema.STATS_SCHEMA_TEXT)(schema.pack_stats(stats))
    for f in dataclasses.fields(LoopStats):
        if f.name != "extra":
            assert same_value(getattr(decoded, f.name), getattr(stats, f.name)), f.name
    assert dict(zip(decoded.extra_keys, decoded.extra_values, strict=True)) == stats.extra
    assert schema.unpack_stats(schema.pack_stats(stats)) == stats


def test_unsupported_field_type_is_refused():
    @dataclasses.dataclass
    class WithText:
        name: str

    with pytest.raises(TypeError, match="no CDR mapping"):
        schema._scalar_fields(WithText)
