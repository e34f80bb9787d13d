"""Fast frame codecs generated from the DBC at import time.

cantools costs tens of microseconds per frame; the 1 kHz loop has a budget of a
few. Each DBC message becomes two small generated Python functions working on one
integer (the frame's bytes read little-endian), so a decode is a handful of
shifts and masks. tests/drivers/test_codec.py checks them bit for bit against
cantools on every message.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cantools.database.can as cantools_can

Values = tuple[float | int, ...]


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """One signal as the generated code sees it (all from the DBC)."""

    name: str
    start_bit: int
    length: int
    is_signed: bool
    scale: float | int
    offset: float | int
    minimum: float | int | None
    maximum: float | int | None
    unit: str

    @property
    def is_identity(self) -> bool:
        return self.scale == 1 and self.offset == 0 and isinstance(self.scale, int) and isinstance(self.offset, int)


class MessageCodec:
    """Encode/decode one DBC message; values are tuples in DBC signal order."""

    def __init__(self, message: cantools_can.Message) -> None:
        _check_supported(message)
        self.name: str = message.name
        self.dbc_frame_id: int = message.frame_id
        self.length: int = message.length
        self.signals: tuple[SignalLayout, ...] = tuple(_layout(s) for s in message.signals)
        self.signal_names: tuple[str, ...] = tuple(s.name for s in self.signals)
        self.decode: Callable[[bytes | bytearray], Values] = _compile_decoder(self)
        self.encode_values: Callable[..., bytes] = _compile_encoder(self)
        self.first_out_of_range: Callable[[Values], int] = _compile_range_check(self)

    def index(self, signal_name: str) -> int:
        """Position of a signal in the decoded tuple (resolve once, outside the loop)."""
        try:
            return self.signal_names.index(signal_name)
        except ValueError:
            raise ValueError(f"message {self.name} has no signal {signal_name!r} (has {', '.join(self.signal_names)})") from None

    def encode(self, **values: float | int) -> bytes:
        """Encode by signal name; every signal must be given."""
        missing = set(self.signal_names) - values.keys()
        extra = values.keys() - set(self.signal_names)
        if missing or extra:
            raise ValueError(f"{self.name}: missing signals {sorted(missing)}, unknown signals {sorted(extra)}")
        return self.encode_values(*(values[name] for name in self.signal_names))

    def decode_dict(self, data: bytes | bytearray) -> dict[str, float | int]:
        return dict(zip(self.signal_names, self.decode(data), strict=True))


def _check_supported(message: cantools_can.Message) -> None:
    for signal in message.signals:
        if signal.byte_order != "little_endian" or signal.is_float or signal.multiplexer_ids:
            raise ValueError(
                f"DBC message {message.name} signal {signal.name}: the generated codec supports "
                "little-endian integer signals without multiplexing only"
            )


def _layout(signal: Any) -> SignalLayout:
    return SignalLayout(
        name=signal.name,
        start_bit=signal.start,
        length=signal.length,
        is_signed=signal.is_signed,
        scale=signal.scale,
        offset=signal.offset,
        minimum=signal.minimum,
        maximum=signal.maximum,
        unit=signal.unit or "",
    )


def _compile(source: str, name: str) -> Callable[..., Any]:
    namespace: dict[str, Any] = {}
    exec(compile(source, f"<codec {name}>", "exec"), namespace)  # noqa: S102 - source generated from the DBC only
    return namespace[name]


def _raw_to_physical(signal: SignalLayout, raw: str) -> str:
    if signal.is_identity:
        return raw
    # Same expression and order as cantools' raw_to_scaled, so floats agree bit for bit.
    return f"{raw} * {signal.scale!r} + {signal.offset!r}"


def _compile_decoder(codec: MessageCodec) -> Callable[[bytes | bytearray], Values]:
    lines = ["def decode(data):", "    raw = _from_bytes(data, 'little')"]
    results = []
    for i, s in enumerate(codec.signals):
        mask = (1 << s.length) - 1
        shifted = f"(raw >> {s.start_bit})" if s.start_bit else "raw"
        lines.append(f"    v{i} = {shifted} & {mask:#x}")
        if s.is_signed:
            sign = 1 << (s.length - 1)
            lines.append(f"    if v{i} & {sign:#x}: v{i} -= {1 << s.length:#x}")
        results.append(_raw_to_physical(s, f"v{i}"))
    lines.append(f"    return ({', '.join(results)},)")
    source = "\n".join(lines)
    namespace: dict[str, Any] = {"_from_bytes": int.from_bytes}
    exec(compile(source, f"<decode {codec.name}>", "exec"), namespace)  # noqa: S102
    return namespace["decode"]


def _compile_encoder(codec: MessageCodec) -> Callable[..., bytes]:
    args = [f"p{i}" for i in range(len(codec.signals))]
    lines = [f"def encode({', '.join(args)}):", "    raw = 0"]
    for i, s in enumerate(codec.signals):
        if s.is_identity:
            lines.append(f"    r = int(p{i})")
        else:
            # cantools: round((value - offset) / scale) for integer signals.
            lines.append(f"    r = round((p{i} - {s.offset!r}) / {s.scale!r})")
        low, high = (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)
        lines.append(f"    if r < {low} or r > {high}: _too_wide({s.name!r}, p{i}, {low}, {high})")
        lines.append(f"    raw |= (r & {(1 << s.length) - 1:#x}) << {s.start_bit}")
    lines.append(f"    return raw.to_bytes({codec.length}, 'little')")
    source = "\n".join(lines)
    name = codec.name

    def too_wide(signal: str, value: float, low: int, high: int) -> None:
        raise ValueError(f"{name}.{signal} = {value!r} does not fit the signal (raw {low}..{high})")

    namespace: dict[str, Any] = {"_too_wide": too_wide}
    exec(compile(source, f"<encode {codec.name}>", "exec"), namespace)  # noqa: S102
    return namespace["encode"]


def _compile_range_check(codec: MessageCodec) -> Callable[[Values], int]:
    """Index of the first decoded value outside the DBC's [min|max], or -1.

    Half a bit of slack: 30000 * 1e-7 is 0.0030000000000000005, not above 0.003.
    """
    lines = ["def first_out_of_range(values):"]
    for i, s in enumerate(codec.signals):
        slack = abs(s.scale) / 2
        conditions = []
        if s.minimum is not None:
            conditions.append(f"values[{i}] < {s.minimum - slack!r}")
        if s.maximum is not None:
            conditions.append(f"values[{i}] > {s.maximum + slack!r}")
        if conditions:
            lines.append(f"    if {' or '.join(conditions)}: return {i}")
    lines.append("    return -1")
    return _compile("\n".join(lines), "first_out_of_range")
