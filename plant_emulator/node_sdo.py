"""An emulated device's object dictionary and its SDO server.

`DeviceDictionary` is what canopen's `SdoServer` reads and writes (the same
get_data / set_data as canopen's LocalNode, whose code this follows), with the
checks a conformant CiA 301 device makes and hooks that let the device act on a
write (heartbeat time, RPDO deadline, transmission type) or answer a read with
a live value (status word, position). `SdoEndpoint` wires canopen's SdoServer to
the node's send function: expedited and segmented transfers, abort codes.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable
from typing import Any

from canopen import objectdictionary
from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable
from canopen.sdo import SdoAbortedError, SdoServer

# CiA 301 SDO abort codes used here
ABORT_UNSUPPORTED_ACCESS = 0x06010000
ABORT_WRITE_ONLY = 0x06010001
ABORT_READ_ONLY = 0x06010002
ABORT_NO_OBJECT = 0x06020000
ABORT_LENGTH_MISMATCH = 0x06070010
ABORT_LENGTH_HIGH = 0x06070012
ABORT_LENGTH_LOW = 0x06070013
ABORT_NO_SUBINDEX = 0x06090011
ABORT_VALUE_RANGE = 0x06090030
ABORT_VALUE_HIGH = 0x06090031
ABORT_VALUE_LOW = 0x06090032
ABORT_DEVICE_STATE = 0x08000022
ABORT_GENERAL = 0x08000000
ABORT_NO_DATA = 0x08000024

Value = int | float | str | bytes | bytearray   # what an entry holds (canopen decodes by its data type)
ReadHook = Callable[[], int]
WriteHook = Callable[[Any], None]   # gets the entry's decoded value (ints here); raise SdoAbortedError to refuse it

logger = logging.getLogger(__name__)


class DeviceDictionary:
    """Values of one device's object dictionary: EDS defaults, written values, live reads."""

    def __init__(self, od: ObjectDictionary) -> None:
        self.object_dictionary = od
        self._values: dict[tuple[int, int], Value] = {}
        self._power_on: dict[tuple[int, int], Value] = {}
        self._reads: dict[tuple[int, int], ReadHook] = {}
        self._writes: dict[tuple[int, int], WriteHook] = {}

    # -- device side (no access checks) --------------------------------------------------
    def value(self, index: int, subindex: int = 0) -> Value:
        key = (index, subindex)
        hook = self._reads.get(key)
        if hook is not None:
            return hook()
        if key in self._values:
            return self._values[key]
        var = self.variable(index, subindex)
        value = var.value if var.value is not None else var.default
        if value is None:
            raise SdoAbortedError(ABORT_NO_DATA)
        return value

    def set_value(self, index: int, subindex: int, value: int) -> None:
        """Set a value as the device itself does (power-on settings, identity)."""
        self.variable(index, subindex)
        self._values[(index, subindex)] = value

    def on_read(self, index: int, subindex: int, hook: ReadHook) -> None:
        self.variable(index, subindex)
        self._reads[(index, subindex)] = hook

    def on_write(self, index: int, subindex: int, hook: WriteHook) -> None:
        self.variable(index, subindex)
        self._writes[(index, subindex)] = hook

    def freeze_power_on(self) -> None:
        """What the values are now is what a reset restores."""
        self._power_on = dict(self._values)

    def restore(self, predicate: Callable[[int], bool] = lambda index: True) -> None:
        """NMT reset: the power-on values of every index the predicate selects, through the write hooks."""
        keys = {key for key in self._values if predicate(key[0])} | {key for key in self._power_on if predicate(key[0])}
        for key in sorted(keys):
            if key in self._power_on:
                self._values[key] = self._power_on[key]
            else:
                del self._values[key]
            hook = self._writes.get(key)
            if hook is not None:
                hook(self.value(*key))

    def variable(self, index: int, subindex: int = 0) -> ODVariable:
        od = self.object_dictionary
        if index not in od:
            raise SdoAbortedError(ABORT_NO_OBJECT)
        entry = od[index]
        if isinstance(entry, (ODRecord, ODArray)):
            if subindex not in entry:
                raise SdoAbortedError(ABORT_NO_SUBINDEX)
            return entry[subindex]
        if subindex != 0:
            raise SdoAbortedError(ABORT_NO_SUBINDEX)
        return entry

    # -- SDO server side (canopen's SdoServer calls these) ------------------------------------
    def get_data(self, index: int, subindex: int, check_readable: bool = False) -> bytes:
        var = self.variable(index, subindex)
        if check_readable and not var.readable:
            raise SdoAbortedError(ABORT_WRITE_ONLY)
        value = self.value(index, subindex)
        if isinstance(value, (bytes, bytearray)):
            return bytes(value)
        return var.encode_raw(value)

    def set_data(self, index: int, subindex: int, data: bytes, check_writable: bool = False) -> None:
        var = self.variable(index, subindex)
        if check_writable and not var.writable:
            raise SdoAbortedError(ABORT_READ_ONLY)
        if var.data_type in objectdictionary.NUMBER_TYPES:
            size = len(var) // 8
            if len(data) > size:
                raise SdoAbortedError(ABORT_LENGTH_HIGH)
            if len(data) < size:
                raise SdoAbortedError(ABORT_LENGTH_LOW)
        value = var.decode_raw(bytes(data))
        if var.data_type in objectdictionary.NUMBER_TYPES and isinstance(value, int | float):
            if var.max is not None and value > var.max:
                raise SdoAbortedError(ABORT_VALUE_HIGH)
            if var.min is not None and value < var.min:
                raise SdoAbortedError(ABORT_VALUE_LOW)
        key = (index, subindex)
        hook = self._writes.get(key)
        if hook is not None:
            hook(value)          # may refuse with an abort; the value is kept only when accepted
        if key not in self._reads:
            self._values[key] = value


class _Outlet:
    """What canopen's SdoServer needs of a network: send_message."""

    def __init__(self, send: Callable[[int, bytes], None]) -> None:
        self.send_message = lambda can_id, data, remote=False: send(can_id, bytes(data))


class SdoEndpoint:
    """canopen's SDO server for one node id (0x600 + id in, 0x580 + id out)."""

    def __init__(self, node_id: int, dictionary: DeviceDictionary, send: Callable[[int, bytes], None]) -> None:
        self.rx_id = 0x600 + node_id
        self.tx_id = 0x580 + node_id
        self.dictionary = dictionary
        self.server = SdoServer(self.rx_id, self.tx_id, dictionary)
        self.server.network = _Outlet(send)   # type: ignore[assignment]  # SdoServer only calls send_message
        self.server._index, self.server._subindex = 0, 0   # an abort before any request names 0000:00
        self.requests = 0

    def handle(self, data: bytes | bytearray) -> bool:
        """One request frame (answered or aborted); False, with nothing sent, for a frame of DLC != 8."""
        if len(data) != 8:
            return False
        self.requests += 1
        try:
            self.server.on_request(self.rx_id, bytearray(data), 0.0)
        except (struct.error, TypeError) as error:  # canopen's server raises these on nonsense it cannot abort
            logger.debug("SDO request %s not answered: %s", bytes(data).hex(), error)
            return False
        return True
