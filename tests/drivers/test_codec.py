"""The generated codecs against cantools, bit for bit, on every DBC message."""

from __future__ import annotations

import math
import random
import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from drivers.protocol import DEFAULT_DBC, CanProtocol

DATABASE = cantools.database.load_file(str(DEFAULT_DBC))
MESSAGES = [m.name for m in DATABASE.messages]


def _raw_bounds(signal: cantools.database.can.Signal) -> tuple[int, int]:
    """Raw values whose physical value lies within the DBC's [min|max]."""
    low = math.ceil((signal.minimum - signal.offset) / signal.scale - 1e-9)
    high = math.floor((signal.maximum - signal.offset) / signal.scale + 1e-9)
    return low, high


def _random_in_range(message: cantools.database.can.Message, rng: random.Random) -> dict[str, float | int]:
    values = {}
    for s in message.signals:
        low, high = _raw_bounds(s)
        raw = rng.choice([low, high, rng.randint(low, high)])
        values[s.name] = s.conversion.raw_to_scaled(raw, decode_choices=False)
    return values


@pytest.mark.parametrize("name", MESSAGES)
def test_encode_matches_cantools_and_round_trips(protocol: CanProtocol, name: str) -> None:
    message = DATABASE.get_message_by_name(name)
    codec = protocol.codec(name)
    rng = random.Random(name)
    for _ in range(200):
        values = _random_in_range(message, rng)
        ours = codec.encode(**values)
        assert ours == message.encode(values, strict=True), values
        decoded = codec.decode_dict(ours)
        for signal in message.signals:
            assert decoded[signal.name] == pytest.approx(values[signal.name], abs=abs(signal.scale) / 2)


@pytest.mark.parametrize("name", MESSAGES)
def test_decode_matches_cantools_bit_for_bit_on_random_payloads(protocol: CanProtocol, name: str) -> None:
    message = DATABASE.get_message_by_name(name)
    codec = protocol.codec(name)
    rng = random.Random(f"payload-{name}")
    for _ in range(300):
        data = bytes(rng.getrandbits(8) for _ in range(message.length))
        reference = message.decode(data, decode_choices=False, scaling=True)
        ours = codec.decode_dict(data)
        assert ours.keys() == reference.keys()
        for key, value in reference.items():
            # repr equality: same type and the very same float bits.
            assert repr(ours[key]) == repr(value), (key, data.hex())


@pytest.mark.parametrize("name", MESSAGES)
def test_range_check_agrees_with_dbc_limits(protocol: CanProtocol, name: str) -> None:
    message = DATABASE.get_message_by_name(name)
    codec = protocol.codec(name)
    rng = random.Random(f"range-{name}")
    for _ in range(300):
        data = bytes(rng.getrandbits(8) for _ in range(message.length))
        physical = message.decode(data, decode_choices=False)
        raw = message.decode(data, decode_choices=False, scaling=False)
        expected_bad = [
            i for i, s in enumerate(message.signals)
            if not _raw_bounds(s)[0] <= raw[s.name] <= _raw_bounds(s)[1]
        ]
        found = codec.first_out_of_range(tuple(physical.values()))
        assert found == (expected_bad[0] if expected_bad else -1)


def test_encode_rejects_values_that_do_not_fit_the_signal(protocol: CanProtocol) -> None:
    codec = protocol.codec("Pressures")
    with pytest.raises(ValueError, match="PressureA"):
        codec.encode(PressureA=2.0e6, PressureB=1e5, PressureSupply=6e5, SyncCounter=1)
    with pytest.raises(ValueError, match="missing"):
        codec.encode(PressureA=1e5)


def test_cantools_dump_opens_the_dbc() -> None:
    cantools_cli = Path(sys.executable).with_name("cantools")
    result = subprocess.run(
        [str(cantools_cli), "dump", str(DEFAULT_DBC)], capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert "Encoder_Position" in result.stdout


def test_dbc_declares_units_ranges_and_cycle_times() -> None:
    for message in DATABASE.messages:
        assert "TransmissionType" in message.dbc.attributes or message.name in ("NMT",), message.name
        for signal in message.signals:
            assert signal.minimum is not None and signal.maximum is not None, (message.name, signal.name)
    assert DATABASE.get_message_by_name("SYNC").cycle_time == 1
    assert DATABASE.get_message_by_name("Pressures").get_signal_by_name("PressureA").unit == "Pa"
    assert DATABASE.get_message_by_name("ValveA_Setpoint").get_signal_by_name("Setpoint").unit == "m"


def test_valve_a_and_b_share_one_layout() -> None:
    for kind in ("Status", "Setpoint"):
        a = DATABASE.get_message_by_name(f"ValveA_{kind}")
        b = DATABASE.get_message_by_name(f"ValveB_{kind}")
        layout = lambda m: [(s.name, s.start, s.length, s.is_signed, s.scale, s.offset, s.minimum, s.maximum)
                            for s in m.signals]
        assert layout(a) == layout(b) and a.length == b.length
