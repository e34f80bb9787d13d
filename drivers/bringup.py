"""Bring-up of CANopen devices over SDO, with the `canopen` library as SDO client.

Before the SYNC/PDO cycle starts, the rig writes each device's settings
(heartbeat times, RPDO deadline, PDO transmission types), reads every one back,
and checks the device type (0x1000) against the EDS. A device that answers
differently stops bring-up with one line naming node, object and value.
The same client reads identity and state for `rig bus scan`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import can
import canopen
from canopen.objectdictionary import ObjectDictionary, ODVariable
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from drivers.eds import device_type, object_name, variable

# canopen logs a timed-out transfer at ERROR; the rig reports it as its own one line instead.
logging.getLogger("canopen").addHandler(logging.NullHandler())

SDO_ABORT_TEXT = {
    0x05040000: "SDO protocol timed out", 0x05040001: "command specifier not valid",
    0x06010000: "unsupported access", 0x06010001: "write-only object", 0x06010002: "read-only object",
    0x06020000: "object does not exist", 0x06070010: "length does not match",
    0x06070012: "length too high", 0x06070013: "length too low", 0x06090011: "sub-index does not exist",
    0x06090030: "value range exceeded", 0x06090031: "value too high", 0x06090032: "value too low",
    0x08000000: "general error", 0x08000022: "not in this device state",
}


class BringUpError(RuntimeError):
    """A device is missing or answers differently; the message is one line naming node and object."""


@dataclass(frozen=True, slots=True)
class SdoSetting:
    index: int
    subindex: int
    value: int


@dataclass(frozen=True)
class DeviceSpec:
    """One device as the config describes it: its EDS (None: a DBC-only device without SDO) and settings."""

    role: str
    node_id: int
    driver: str
    od: ObjectDictionary | None
    settings: tuple[SdoSetting, ...] = ()

    @property
    def label(self) -> str:
        return f"{self.role} (node {self.node_id:#04x})"

    @property
    def expected_device_type(self) -> int | None:
        return device_type(self.od) if self.od is not None else None


@dataclass(frozen=True)
class Identity:
    device_type: int
    vendor_id: int
    product_code: int
    revision: int
    serial: int


@dataclass
class BringUpReport:
    identities: dict[str, Identity] = field(default_factory=dict)
    writes: int = 0


def abort_text(code: int) -> str:
    return f"SDO abort {code:#010x} ({SDO_ABORT_TEXT.get(code, 'see CiA 301')})"


FrameTap = Callable[[can.Message], object]


class _TappedNetwork(canopen.Network):
    """canopen's Network that also hands every frame it sends to a tap (the rig's log keeps the bring-up)."""

    def __init__(self, bus: can.BusABC, sent: FrameTap) -> None:
        super().__init__(bus)
        self._sent = sent

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        super().send_message(can_id, data, remote)
        self._sent(can.Message(timestamp=time.time(), arbitration_id=can_id, data=bytes(data),
                               is_extended_id=can_id > 0x7FF, is_remote_frame=remote, is_rx=False))


class _Tap(can.Listener):
    def __init__(self, received: FrameTap) -> None:
        self._received = received

    def on_message_received(self, msg: can.Message) -> None:
        self._received(msg)


@contextmanager
def sdo_network(bus: can.BusABC, sent: FrameTap | None = None,
                received: FrameTap | None = None) -> Iterator[canopen.Network]:
    """canopen's Network on the rig's own bus, with a receive thread only while the block runs.

    The cycle reads the bus itself afterwards: the notifier is stopped (never the bus) on exit.
    sent, received: called with each frame the network sends and each frame the bus delivers meanwhile.
    """
    network = _TappedNetwork(bus, sent) if sent is not None else canopen.Network(bus)
    listeners = list(network.listeners) + ([_Tap(received)] if received is not None else [])
    network.notifier = can.Notifier(bus, listeners, timeout=0.01)
    try:
        yield network
    finally:
        network.notifier.stop(timeout=2.0)
        network.notifier = None


def remote_node(network: canopen.Network, spec: DeviceSpec, timeout_s: float) -> canopen.RemoteNode:
    """canopen's view of one device with an EDS (no retry: a silent node costs one timeout)."""
    if spec.od is None:
        raise ValueError(f"{spec.label} has no EDS (a dbc device): no SDO")
    node = canopen.RemoteNode(spec.node_id, spec.od)
    node.sdo.RESPONSE_TIMEOUT = timeout_s
    node.sdo.MAX_RETRIES = 1          # canopen counts the first try: 1 means no retry
    network.add_node(node)
    return node


def read_identity(node: canopen.RemoteNode, spec: DeviceSpec) -> Identity:
    def read(index: int, subindex: int = 0) -> int:
        return _sdo_read(node, spec, index, subindex)

    return Identity(read(0x1000), read(0x1018, 1), read(0x1018, 2), read(0x1018, 3), read(0x1018, 4))


def answers(node: canopen.RemoteNode) -> bool:
    """Whether the node answers an SDO read of 0x1000 at all (an abort is an answer)."""
    try:
        node.sdo.upload(0x1000, 0)
    except SdoAbortedError:
        return True
    except SdoCommunicationError:
        return False
    return True


def bring_up(network: canopen.Network, specs: Sequence[DeviceSpec], timeout_s: float) -> BringUpReport:
    """Check, write and read back every SDO device's settings; BringUpError on the first difference."""
    report = BringUpReport()
    specs = [spec for spec in specs if spec.od is not None]
    nodes = {spec.role: remote_node(network, spec, timeout_s) for spec in specs}
    silent = [spec.label for spec in specs if not answers(nodes[spec.role])]
    if silent:
        timeout = nodes[specs[0].role].sdo.RESPONSE_TIMEOUT
        raise BringUpError(f"no SDO answer within {timeout:g} s from: {', '.join(silent)}")
    for spec in specs:
        node = nodes[spec.role]
        identity = read_identity(node, spec)
        expected = spec.expected_device_type
        if identity.device_type != expected:
            raise BringUpError(f"{spec.label}: 0x1000 device type is {identity.device_type:#010x}, "
                               f"its EDS ({spec.driver}) says {expected:#010x}")
        report.identities[spec.role] = identity
        for setting in spec.settings:
            _sdo_write(node, spec, setting)
            report.writes += 1
        for setting in spec.settings:
            got = _sdo_read(node, spec, setting.index, setting.subindex)
            if got != setting.value:
                raise BringUpError(f"{spec.label}: {object_name(spec.od, setting.index, setting.subindex)} "
                                   f"reads {got} after writing {setting.value}")
    return report


def _sdo_read(node: canopen.RemoteNode, spec: DeviceSpec, index: int, subindex: int) -> int:
    what = object_name(spec.od, index, subindex)
    try:
        data = node.sdo.upload(index, subindex)
    except SdoAbortedError as error:
        raise BringUpError(f"{spec.label}: reading {what}: {abort_text(error.code)}") from None
    except SdoCommunicationError:
        raise BringUpError(f"{spec.label}: no SDO answer within {node.sdo.RESPONSE_TIMEOUT:g} s "
                           f"(reading {what})") from None
    var = _variable(spec.od, index, subindex)
    value = var.decode_raw(data) if var is not None else int.from_bytes(data, "little")
    if not isinstance(value, int):
        raise BringUpError(f"{spec.label}: {what} is no number ({value!r})")
    return value


def _sdo_write(node: canopen.RemoteNode, spec: DeviceSpec, setting: SdoSetting) -> None:
    what = object_name(spec.od, setting.index, setting.subindex)
    var = _variable(spec.od, setting.index, setting.subindex)
    if var is None:
        raise BringUpError(f"{spec.label}: its EDS has no {what}")
    try:
        node.sdo.download(setting.index, setting.subindex, var.encode_raw(setting.value))
    except SdoAbortedError as error:
        raise BringUpError(f"{spec.label}: writing {what} = {setting.value}: {abort_text(error.code)}") from None
    except SdoCommunicationError:
        raise BringUpError(f"{spec.label}: no SDO answer within {node.sdo.RESPONSE_TIMEOUT:g} s "
                           f"(writing {what})") from None


def _variable(od: ObjectDictionary | None, index: int, subindex: int) -> ODVariable | None:
    try:
        return variable(od, index, subindex) if od is not None else None
    except KeyError:
        return None
