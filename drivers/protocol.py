"""The rig's CAN protocol: the DBC, rebased onto the configured node ids.

drivers/rig.dbc is the single source of truth for layouts, scaling, ranges and
cycle times. It is written for the default node ids (its NodeId node
attributes); `CanProtocol` moves every node-addressed frame (EMCY, PDOs,
heartbeat: CANopen function code + node id) onto the node ids a rig configures.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from enum import IntEnum, IntFlag
from functools import lru_cache
from pathlib import Path

import can
import cantools

from drivers.codec import MessageCodec, Values
from pneumatics.cylinder import ValveLayout

DEFAULT_DBC = Path(__file__).with_name("rig.dbc")

# Frames whose id is not node-addressed (broadcast) keep their DBC id.
BROADCAST_IDS = frozenset({0x000, 0x001, 0x080})
SYNC_COUNTER_MAX = 240  # CiA 301 synchronous counter overflow value

# CANopen PDO transmission types as used in the DBC's TransmissionType attribute.
TRANSMISSION_EVENT = 254
TRANSMISSION_TIMER = 255


class NmtState(IntEnum):
    BOOT_UP = 0
    STOPPED = 4
    OPERATIONAL = 5
    PRE_OPERATIONAL = 127


class NmtCommand(IntEnum):
    START = 1
    STOP = 2
    ENTER_PRE_OPERATIONAL = 128
    RESET_NODE = 129
    RESET_COMMUNICATION = 130


class ControlWord(IntFlag):
    ENABLE = 0x01
    FAULT_RESET = 0x02


class StatusWord(IntFlag):
    ENABLED = 0x01
    FAULT = 0x02
    SAFE_POSITION = 0x04
    SETPOINT_CLAMPED = 0x08


class EStopReason(IntEnum):
    BUTTON = 1
    DEVICE_FAULT = 2
    SOFTWARE_TRIP = 3
    FAULT_INJECTION = 4


@dataclass(frozen=True, slots=True)
class NodeIds:
    """CANopen node ids (1..127) of the rig's nodes; the defaults are the DBC's."""

    rig: int = 0x01
    encoder: int = 0x10
    pressures: int = 0x20
    valve_a: int = 0x30
    valve_b: int = 0x31

    def __post_init__(self) -> None:
        seen: dict[int, str] = {}
        for f in fields(self):
            node = getattr(self, f.name)
            if not isinstance(node, int) or not 1 <= node <= 127:
                raise ValueError(f"node id {f.name} = {node!r}: must be an integer 1..127")
            if node in seen:
                raise ValueError(f"node id {node:#x} given to both {seen[node]} and {f.name}")
            seen[node] = f.name


# DBC node name -> NodeIds field
ROLE_OF_DBC_NODE = {
    "RigMaster": "rig",
    "Encoder": "encoder",
    "Pressures": "pressures",
    "ValveA": "valve_a",
    "ValveB": "valve_b",
}


@dataclass(frozen=True, slots=True)
class FrameIds:
    """Actual 11-bit ids for one node-id assignment."""

    nmt: int
    estop: int
    sync: int
    encoder: int
    pressures: int
    valve_status: tuple[int, int]      # (A, B)
    valve_setpoint: tuple[int, int]    # (A, B)
    heartbeat: Mapping[str, int]       # role -> id
    emcy: Mapping[str, int]            # role -> id (devices only)


@dataclass(frozen=True, slots=True)
class ScheduledFrame:
    """A frame of the periodic traffic of one layout, as the bus-load count sees it."""

    name: str
    data_bytes: int
    per_cycle: float      # frames per loop cycle (1/N for every Nth SYNC)


class CanProtocol:
    """The DBC with codecs and ids for one node-id assignment.

    sync_dividers overrides the DBC's TransmissionType (send on every Nth SYNC)
    of synchronous TPDOs, e.g. {"ValveA_Status": 1}; a rig's devices must be
    configured the same way.
    """

    def __init__(
        self,
        node_ids: NodeIds | None = None,
        dbc_path: Path | str = DEFAULT_DBC,
        sync_dividers: Mapping[str, int] | None = None,
    ) -> None:
        self.node_ids = node_ids or NodeIds()
        self.database = _load_database(str(dbc_path))
        self._default_node_of_role = _default_node_ids(self.database)
        self.codecs: dict[str, MessageCodec] = {m.name: MessageCodec(m) for m in self.database.messages}
        self.frame_id: dict[str, int] = {m.name: self._rebase(m.frame_id) for m in self.database.messages}
        self._by_id: dict[int, MessageCodec] = {}
        for name, frame_id in self.frame_id.items():
            if frame_id in self._by_id:
                raise ValueError(f"node ids make {name} and {self._by_id[frame_id].name} share id {frame_id:#x}")
            self._by_id[frame_id] = self.codecs[name]
        self.name_of_id: dict[int, str] = {i: c.name for i, c in self._by_id.items()}
        self._dividers = self._sync_dividers(sync_dividers or {})
        self.ids = self._frame_ids()

    # -- ids --------------------------------------------------------------
    def _rebase(self, dbc_id: int) -> int:
        if dbc_id in BROADCAST_IDS:
            return dbc_id
        function_code, default_node = dbc_id & 0x780, dbc_id & 0x7F
        for role, node in self._default_node_of_role.items():
            if node == default_node:
                return function_code | getattr(self.node_ids, role)
        raise ValueError(f"DBC id {dbc_id:#x}: node {default_node:#x} is no node's NodeId in the DBC")

    def _frame_ids(self) -> FrameIds:
        f = self.frame_id
        return FrameIds(
            nmt=f["NMT"], estop=f["EStop"], sync=f["SYNC"],
            encoder=f["Encoder_Position"], pressures=f["Pressures"],
            valve_status=(f["ValveA_Status"], f["ValveB_Status"]),
            valve_setpoint=(f["ValveA_Setpoint"], f["ValveB_Setpoint"]),
            heartbeat={role: f[f"Heartbeat_{dbc}"] for dbc, role in ROLE_OF_DBC_NODE.items()},
            emcy={role: f[f"EMCY_{dbc}"] for dbc, role in ROLE_OF_DBC_NODE.items() if dbc != "RigMaster"},
        )

    def codec(self, name: str) -> MessageCodec:
        try:
            return self.codecs[name]
        except KeyError:
            raise ValueError(f"no message {name!r} in the DBC") from None

    def require_signals(self, name: str, expected: tuple[str, ...]) -> MessageCodec:
        """The codec, after checking the DBC still has the signal order this code was written for."""
        codec = self.codec(name)
        if codec.signal_names != expected:
            raise ValueError(f"DBC message {name} has signals {codec.signal_names}, the drivers expect {expected}")
        return codec

    def codec_for_id(self, frame_id: int) -> MessageCodec | None:
        return self._by_id.get(frame_id)

    def message(self, name: str, *values: float | int) -> can.Message:
        """A ready frame from values in DBC signal order (the device-side fast path)."""
        codec = self.codecs[name]
        return can.Message(
            arbitration_id=self.frame_id[name], data=codec.encode_values(*values), is_extended_id=False,
        )

    def decode(self, msg: can.Message) -> tuple[str, Values] | None:
        """(message name, values) for a frame of ours with the right DLC, else None."""
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return None
        codec = self._by_id.get(msg.arbitration_id)
        if codec is None or len(msg.data) != codec.length:
            return None
        return codec.name, codec.decode(msg.data)

    # -- DBC attributes -----------------------------------------------------
    def attribute(self, message_name: str, attribute: str) -> int | float | None:
        """A message's numeric DBC attribute (or the attribute's default); None when neither exists."""
        message = self.database.get_message_by_name(message_name)
        value = message.dbc.attributes.get(attribute) if message.dbc else None
        if value is not None:
            return _number(value.value, f"{message_name}.{attribute}")
        specifics = self.database.dbc
        definition = specifics.attribute_definitions.get(attribute) if specifics else None
        if definition is None or definition.default_value is None:
            return None
        return _number(definition.default_value, f"{attribute} (default)")

    def _required(self, message_name: str, attribute: str) -> int | float:
        value = self.attribute(message_name, attribute)
        if value is None:
            raise ValueError(f"DBC: {message_name} has no {attribute} and the attribute no default")
        return value

    @property
    def encoder_resolution_m(self) -> float:
        signal = self.database.get_message_by_name("Encoder_Position").get_signal_by_name("Position")
        if signal.dbc is None:
            raise ValueError("DBC: Encoder_Position.Position has no ResolutionMetresPerCount")
        return float(_number(signal.dbc.attributes["ResolutionMetresPerCount"].value, "ResolutionMetresPerCount"))

    @property
    def bitrate(self) -> int:
        if self.database.dbc is None:
            raise ValueError("DBC: no Baudrate attribute")
        return int(_number(self.database.dbc.attributes["Baudrate"].value, "Baudrate"))

    def heartbeat_period_s(self, role: str) -> float:
        name = f"Heartbeat_{_dbc_node_of_role(role)}"
        return float(self._required(name, "GenMsgCycleTime")) / 1000.0

    def _sync_dividers(self, overrides: Mapping[str, int]) -> dict[str, int]:
        dividers = {}
        for message in self.database.messages:
            kind = int(self._required(message.name, "TransmissionType"))
            if 1 <= kind <= SYNC_COUNTER_MAX:
                dividers[message.name] = kind
        for name, n in overrides.items():
            if name not in dividers:
                raise ValueError(f"sync divider for {name!r}: not a synchronous message of the DBC")
            if not isinstance(n, int) or not 1 <= n <= SYNC_COUNTER_MAX:
                raise ValueError(f"sync divider for {name} = {n!r}: must be an integer 1..{SYNC_COUNTER_MAX}")
            dividers[name] = n
        return dividers

    def sync_divider(self, name: str) -> int | None:
        """N of a synchronous message (sent on every Nth SYNC), None for timer/event frames."""
        return self._dividers.get(name)

    def due_on_sync(self, name: str, sync_counter: int) -> bool:
        """Whether a device answers this SYNC with message `name` (CANopen: every Nth SYNC)."""
        n = self._dividers.get(name)
        return n is not None and sync_counter % n == 0

    # -- traffic --------------------------------------------------------------
    def used_messages(self, layout: ValveLayout) -> list[str]:
        """The messages a rig of this layout uses (ValveB_* only with two valves)."""
        with_b = layout.valve_count == 2
        return [m.name for m in self.database.messages if with_b or "ValveB" not in m.name]

    def cycle_frames(self, layout: ValveLayout, period_s: float) -> list[ScheduledFrame]:
        """The periodic traffic of one layout: synchronous frames and timer frames (heartbeats)."""
        frames = []
        for name in self.used_messages(layout):
            length = self.codecs[name].length
            divider = self._dividers.get(name)
            if divider is not None:
                frames.append(ScheduledFrame(name, length, 1.0 / divider))
            elif self.attribute(name, "TransmissionType") == TRANSMISSION_TIMER:
                cycle_s = float(self._required(name, "GenMsgCycleTime")) / 1000.0
                frames.append(ScheduledFrame(name, length, period_s / cycle_s))
        return frames

    def rig_tx_ids(self, layout: ValveLayout) -> frozenset[int]:
        """Ids the rig itself sends (its own frames to drop on echoing transports).

        The e-stop id is not among them: any node may send it, and the rig must hear others'.
        """
        names = ["NMT", "SYNC", "Heartbeat_RigMaster", "ValveA_Setpoint"]
        if layout.valve_count == 2:
            names.append("ValveB_Setpoint")
        return frozenset(self.frame_id[n] for n in names)

    def device_tx_ids(self, layout: ValveLayout) -> frozenset[int]:
        """Ids the devices (or the emulator impersonating them) send."""
        rig = self.rig_tx_ids(layout) | {self.ids.estop}
        return frozenset(self.frame_id[n] for n in self.used_messages(layout)) - rig


def next_sync_counter(counter: int) -> int:
    return 1 if counter >= SYNC_COUNTER_MAX else counter + 1


def _dbc_node_of_role(role: str) -> str:
    for dbc, r in ROLE_OF_DBC_NODE.items():
        if r == role:
            return dbc
    raise ValueError(f"unknown node role {role!r} (one of {', '.join(ROLE_OF_DBC_NODE.values())})")


def _number(value: object, what: str) -> int | float:
    if isinstance(value, int | float):
        return value
    raise ValueError(f"DBC: {what} is {value!r}, not a number")


@lru_cache(maxsize=4)
def _load_database(path: str) -> cantools.database.can.Database:
    try:
        database = cantools.database.load_file(path, database_format="dbc", strict=True)
    except (OSError, cantools.database.UnsupportedDatabaseFormatError, ValueError) as error:
        raise ValueError(f"cannot load DBC {path}: {str(error).splitlines()[0]}") from None
    if not isinstance(database, cantools.database.can.Database):
        raise ValueError(f"cannot load DBC {path}: not a CAN database")
    return database


def _default_node_ids(database: cantools.database.can.Database) -> dict[str, int]:
    ids = {}
    for node in database.nodes:
        if node.name not in ROLE_OF_DBC_NODE:
            raise ValueError(f"DBC node {node.name} is not one of {', '.join(ROLE_OF_DBC_NODE)}")
        ids[ROLE_OF_DBC_NODE[node.name]] = int(node.dbc.attributes["NodeId"].value)
    return ids


# -- bus load ------------------------------------------------------------------
def frame_bits_worst_case(data_bytes: int) -> int:
    """Bits on the wire of a standard (11-bit id) data frame, worst-case stuffing, with intermission.

    SOF, id 11, RTR, IDE, r0, DLC 4, data, CRC 15 = 34 + 8n bits are stuffed (at
    most one stuff bit per 4 after the first); CRC delimiter, ACK 2, EOF 7 and
    the 3-bit intermission are not (Davis et al., 2007: 8n + 47 + floor((34 + 8n - 1)/4)).
    """
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"classic CAN frames carry 0..8 data bytes, not {data_bytes}")
    stuffed_region = 34 + 8 * data_bytes
    return stuffed_region + 13 + (stuffed_region - 1) // 4


def bus_load(frames_per_cycle: Iterable[tuple[int, float]], bitrate: float, period: float) -> float:
    """Worst-case bus load (0..1) of (data_bytes, frames per cycle) pairs sent every `period` seconds."""
    if bitrate <= 0 or period <= 0:
        raise ValueError(f"bitrate ({bitrate}) and period ({period}) must be positive")
    bits = sum(frame_bits_worst_case(n) * count for n, count in frames_per_cycle)
    return bits / (bitrate * period)


def layout_bus_load(protocol: CanProtocol, layout: ValveLayout, period_s: float, bitrate: float | None = None) -> float:
    frames = protocol.cycle_frames(layout, period_s)
    return bus_load(((f.data_bytes, f.per_cycle) for f in frames), bitrate or protocol.bitrate, period_s)
