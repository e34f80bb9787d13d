"""The emulated CANopen devices: encoder, pressure transmitters, valve amplifier(s).

Each device composes what a CiA 301 slave is made of (as canopen's LocalNode
does): an NMT slave, a heartbeat producer, an EMCY producer, its object
dictionary with an SDO server, and one TPDO kept ready to send. The valve adds
its RPDO (control word + set-point), the RPDO deadline (0x1400:05) and the
consumer of the rig's heartbeat (0x1016) with the error behaviour of 0x1029.
No physics and no bus here: the node samples the plant, fills the frames and
sends what the devices hand it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import can
from canopen.objectdictionary import ObjectDictionary
from canopen.sdo import SdoAbortedError

from drivers.catalogue import TPDO_MESSAGES
from drivers.device_side import DeviceSide
from drivers.protocol import SYNC_COUNTER_MAX, CanProtocol, ControlWord, StatusWord
from plant_emulator.node_emcy import (
    EMCY_HEARTBEAT_ERROR,
    EMCY_PDO_LENGTH_LONG,
    EMCY_PDO_LENGTH_SHORT,
    EMCY_PROTOCOL_ERROR,
    EMCY_RPDO_TIMEOUT,
    EmcyProducer,
)
from plant_emulator.node_heartbeat import HeartbeatConsumer, HeartbeatProducer
from plant_emulator.node_nmt import NmtReset, NmtSlave
from plant_emulator.node_sdo import ABORT_VALUE_RANGE, DeviceDictionary, SdoEndpoint

Send = Callable[[can.Message], object]

RPDO_MESSAGES = {"valve_a": "ValveA_Setpoint", "valve_b": "ValveB_Setpoint"}


@dataclass(frozen=True, slots=True)
class DeviceSettings:
    """Power-on values a device takes over its EDS defaults (the rig may change them by SDO)."""

    heartbeat_period_s: float = 0.1
    self_starting: bool = False
    sdo: bool = True                      # False: a DBC-only device (no SDO server)
    device_type: int | None = None        # None: the EDS's 0x1000
    tpdo_every: int | None = None         # None: the DBC's TransmissionType
    sync_counter: bool = True             # False: its TPDO ends before the SYNC-counter byte (a catalogue device)
    # valves only
    rig_node_id: int = 0x01
    rig_heartbeat_timeout_s: float = 0.3  # 0x1016
    rpdo_deadline_s: float = 0.0          # 0x1400:05 (0: off, CiA 301's default)


class TpdoSchedule:
    """Synchronous TPDO: sent on every Nth SYNC (0x1800:02 = N). With a SYNC counter: when counter % N == 0,
    without one (CiA 301 allows a SYNC of DLC 0): every Nth SYNC the device counts itself."""

    def __init__(self, every: int) -> None:
        self.every = every
        self._count = 0

    def due(self, counter: int) -> bool:
        every = self.every
        if every == 1:
            return True
        if counter:
            return counter % every == 0
        self._count += 1
        if self._count >= every:
            self._count = 0
            return True
        return False


class PreparedFrame:
    """A TPDO filled when its values are known; a SYNC only stamps the counter byte and sends it."""

    def __init__(self, protocol: CanProtocol, message: str, with_counter: bool = True) -> None:
        codec = protocol.codec(message)
        self.codec = codec
        self._encode = codec.encode_values
        counter = codec.signals[codec.index("SyncCounter")]
        if counter.start_bit % 8 or counter.length != 8:
            raise ValueError(f"{message}.SyncCounter must be one whole byte of the frame")
        self._counter_byte = counter.start_bit // 8
        self.with_counter = with_counter
        # Without the counter (a catalogue device that cannot map object 0x2000) the frame ends before it.
        if not with_counter and self._counter_byte != codec.length - 1:
            raise ValueError(f"{message}.SyncCounter is not the last byte: it cannot be left out")
        self._length = codec.length if with_counter else codec.length - 1
        self.msg = protocol.message(message, *([0] * len(codec.signals)))
        if not with_counter:
            self.msg.data = self.msg.data[: self._length]
            self.msg.dlc = self._length

    def fill(self, *values: float | int) -> None:
        """Every signal but the counter, in DBC order (the counter is last)."""
        self.msg.data[:] = self._encode(*values, 0)[: self._length]

    def stamp(self, counter: int) -> can.Message:
        if self.with_counter:
            self.msg.data[self._counter_byte] = counter
        return self.msg

    def raw(self, signal: str) -> int:
        """A signal's raw value as it is in the frame now (SDO reads of mapped objects)."""
        layout = self.codec.signals[self.codec.index(signal)]
        data = bytes(self.msg.data).ljust(self.codec.length, b"\0")
        raw = (int.from_bytes(data, "little") >> layout.start_bit) & ((1 << layout.length) - 1)
        if layout.is_signed and raw & (1 << (layout.length - 1)):
            raw -= 1 << layout.length
        return raw


class EmulatedDevice:
    """One CiA 301 slave: NMT, heartbeat producer, EMCY, object dictionary + SDO, one synchronous TPDO."""

    def __init__(self, role: str, node_id: int, protocol: CanProtocol, side: DeviceSide, od: ObjectDictionary,
                 settings: DeviceSettings, send: Send) -> None:
        self.role = role
        self.node_id = node_id
        self.settings = settings
        self._side = side
        self._send = send
        self.nmt = NmtSlave(node_id, settings.self_starting)
        self.heartbeat = HeartbeatProducer(settings.heartbeat_period_s)
        self.emcy = EmcyProducer(lambda code, register: side.emcy(role, code, register), send)
        self.tpdo = PreparedFrame(protocol, TPDO_MESSAGES[role], with_counter=settings.sync_counter)
        every = settings.tpdo_every or protocol.sync_divider(TPDO_MESSAGES[role]) or 1
        self.schedule = TpdoSchedule(every)
        self.dictionary = DeviceDictionary(od)
        self.sdo = SdoEndpoint(node_id, self.dictionary, self._send_sdo) if settings.sdo else None
        self.last_counter = 0
        self._configure_dictionary(settings)
        self.dictionary.freeze_power_on()

    # -- object dictionary ---------------------------------------------------------
    def _configure_dictionary(self, settings: DeviceSettings) -> None:
        d = self.dictionary
        d.set_value(0x1017, 0, round(settings.heartbeat_period_s * 1000))
        d.set_value(0x1018, 4, self.node_id)                     # serial number: the node id
        if settings.device_type is not None:
            d.set_value(0x1000, 0, settings.device_type)
        d.set_value(0x1800, 2, self.schedule.every)
        d.on_read(0x1001, 0, lambda: self.emcy.error_register)
        d.on_read(0x2000, 0, lambda: self.last_counter)
        d.on_write(0x1017, 0, lambda ms: self.heartbeat.set_period(ms / 1000.0))
        d.on_write(0x1800, 2, self._set_transmission_type)

    def _set_transmission_type(self, kind: int) -> None:
        if not 1 <= kind <= SYNC_COUNTER_MAX:
            raise SdoAbortedError(ABORT_VALUE_RANGE)   # only synchronous cyclic TPDOs (1..240) here
        self.schedule = TpdoSchedule(kind)

    def _send_sdo(self, can_id: int, data: bytes) -> None:
        self._send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    # -- NMT -------------------------------------------------------------------------
    def boot(self, now_s: float) -> None:
        """Power-on or reset: boot-up message, then pre-operational (or operational when self-starting)."""
        self._send(self._side.boot_up(self.role))
        self.nmt.boot()
        self.heartbeat.restart(now_s)
        self.on_state_change()

    def nmt_command(self, command: int, now_s: float) -> None:
        reset = self.nmt.command(command)
        if reset is NmtReset.NODE:
            self.dictionary.restore()
            self.application_reset()
        elif reset is NmtReset.COMMUNICATION:
            self.dictionary.restore(lambda index: 0x1000 <= index < 0x2000)
        if reset is not NmtReset.NONE:
            self.boot(now_s)
        else:
            self.on_state_change()

    def application_reset(self) -> None:
        self.emcy.active.clear()
        self.emcy.error_register = 0

    def on_state_change(self) -> None:
        """Hook for devices that act when they leave operational."""

    def heartbeat_frame(self) -> can.Message:
        return self._side.heartbeat(self.role, self.nmt.state)

    @property
    def answers_sync(self) -> bool:
        return self.nmt.operational

    def handle_sdo(self, msg: can.Message) -> bool:
        """SDO in pre-operational and operational (CiA 301: not when stopped)."""
        if self.sdo is None or self.nmt.stopped:
            return False
        return self.sdo.handle(msg.data)


class EncoderDevice(EmulatedDevice):
    def fill(self, counts: int) -> None:
        self.tpdo.fill(counts)

    def _configure_dictionary(self, settings: DeviceSettings) -> None:
        super()._configure_dictionary(settings)
        self.dictionary.on_read(0x6004, 0, lambda: self.tpdo.raw("Position"))


class PressureDevice(EmulatedDevice):
    def fill(self, pressure_a_pa: float, pressure_b_pa: float, supply_pa: float) -> None:
        self.tpdo.fill(pressure_a_pa, pressure_b_pa, supply_pa)

    def _configure_dictionary(self, settings: DeviceSettings) -> None:
        super()._configure_dictionary(settings)
        for sub, signal in ((1, "PressureA"), (2, "PressureB"), (3, "PressureSupply")):
            self.dictionary.on_read(0x7130, sub, functools.partial(self.tpdo.raw, signal))


class ValveDevice(EmulatedDevice):
    """A valve amplifier: set-point RPDO in, status TPDO out, safe position on any communication fault.

    Safe position (spool 0, latched until a control word with fault reset) on: the rig's heartbeat
    lost (EMCY 0x8130, then the NMT state 0x1029:01 names), the RPDO deadline missed while enabled
    (EMCY 0x8250), a set-point outside its signal's range (EMCY 0x8200), an e-stop frame (no EMCY).
    A set-point beyond the valve's stroke (max_spool_m) is clamped and flagged in the status word.
    A wrong-length RPDO is not applied (EMCY 0x8210 short / 0x8220 long).
    """

    def __init__(self, role: str, node_id: int, protocol: CanProtocol, side: DeviceSide, od: ObjectDictionary,
                 settings: DeviceSettings, send: Send, index: int, max_spool_m: float) -> None:
        self.index = index
        self.max_spool_m = max_spool_m
        self.enabled = False
        self.setpoint_m = 0.0
        self.control_word = 0
        self.clamped = False
        self.safe_reason: str | None = None   # "heartbeat", "rpdo_deadline", "setpoint_range", "estop"
        self.deadline_s = settings.rpdo_deadline_s
        self.last_rpdo_s: float | None = None
        self.rig_node_id = settings.rig_node_id
        self.consumer = HeartbeatConsumer(settings.rig_node_id, settings.rig_heartbeat_timeout_s)
        self.rpdo_codec = protocol.codec(RPDO_MESSAGES[role])
        self._decode = self.rpdo_codec.decode
        self._out_of_range = self.rpdo_codec.first_out_of_range
        self.setpoints = 0
        self.setpoints_ignored = 0
        self.length_errors = 0
        super().__init__(role, node_id, protocol, side, od, settings, send)

    def _configure_dictionary(self, settings: DeviceSettings) -> None:
        super()._configure_dictionary(settings)
        d = self.dictionary
        d.set_value(0x1016, 1, self.consumer.entry)
        d.set_value(0x1400, 5, round(settings.rpdo_deadline_s * 1000))
        d.on_write(0x1016, 1, self._set_consumer)
        d.on_write(0x1400, 5, lambda ms: setattr(self, "deadline_s", ms / 1000.0))
        d.on_read(0x6041, 0, self.status_word)
        d.on_read(0x6301, 1, lambda: self.tpdo.raw("SpoolActual"))
        d.on_read(0x6040, 0, lambda: self.control_word)
        d.on_read(0x6300, 1, lambda: round(self.setpoint_m / self.rpdo_codec.signals[1].scale))
        d.on_write(0x6040, 0, lambda word: self.apply(word, self.setpoint_m))
        d.on_write(0x6300, 1, lambda raw: self.apply(self.control_word, raw * self.rpdo_codec.signals[1].scale))

    def _set_consumer(self, entry: int) -> None:
        node = (entry >> 16) & 0xFF
        if node not in (0, self.rig_node_id) or entry >> 24:
            raise SdoAbortedError(ABORT_VALUE_RANGE)   # this amplifier watches the rig (or nothing)
        self.consumer.configure(entry)

    # -- state -------------------------------------------------------------------------
    @property
    def command_m(self) -> float:
        """What the amplifier drives the spool to: the setpoint, or 0 (safe position)."""
        return self.setpoint_m if self.enabled and self.safe_reason is None else 0.0

    def status_word(self) -> int:
        word = 0
        if self.enabled and self.safe_reason is None:
            word |= StatusWord.ENABLED
        else:
            word |= StatusWord.SAFE_POSITION
        if self.safe_reason not in (None, "estop"):
            word |= StatusWord.FAULT
        if self.clamped:
            word |= StatusWord.SETPOINT_CLAMPED
        return int(word)

    def fill(self, spool_actual_m: float) -> None:
        self.tpdo.fill(self.status_word(), spool_actual_m)

    def go_safe(self, reason: str | None) -> None:
        self.enabled = False
        self.setpoint_m = 0.0
        self.last_rpdo_s = None
        if reason is not None and self.safe_reason is None:
            self.safe_reason = reason

    def on_state_change(self) -> None:
        if not self.nmt.operational:
            self.go_safe(None)   # a valve that stops taking setpoints holds its safe position

    def application_reset(self) -> None:
        super().application_reset()
        self.safe_reason = None

    # -- the set-point RPDO ------------------------------------------------------------------
    def on_rpdo(self, data: bytes | bytearray, now_s: float) -> bool:
        """One set-point frame; True when it was applied."""
        if not self.nmt.operational:
            self.setpoints_ignored += 1
            return False
        size = self.rpdo_codec.length
        if len(data) != size:
            self.length_errors += 1
            self.emcy.signal(EMCY_PDO_LENGTH_SHORT if len(data) < size else EMCY_PDO_LENGTH_LONG)
            return False
        values = self._decode(data)
        if self._out_of_range(values) >= 0:
            # Not a set-point this valve can be given (outside the signal's range): safe, not clamped.
            self.go_safe("setpoint_range")
            self.emcy.signal(EMCY_PROTOCOL_ERROR)
            return False
        self.setpoints += 1
        self.apply(int(values[0]), float(values[1]))
        self.last_rpdo_s = now_s if self.enabled else None
        return True

    def apply(self, word: int, setpoint_m: float) -> None:
        """Control word + set-point, from the RPDO or an SDO write of 0x6040 / 0x6300."""
        if word & ControlWord.FAULT_RESET:
            self.safe_reason = None
            self.emcy.clear()
        limit = self.max_spool_m
        self.clamped = abs(setpoint_m) > limit
        if self.clamped:
            setpoint_m = math.copysign(limit, setpoint_m)
        self.control_word = word
        self.enabled = bool(word & ControlWord.ENABLE) and self.nmt.operational
        self.setpoint_m = setpoint_m if self.enabled else 0.0

    # -- watchdogs ---------------------------------------------------------------------------------
    def check_deadline(self, now_s: float) -> bool:
        """RPDO deadline (event timer 0x1400:05), watched while enabled; True when it trips now."""
        last = self.last_rpdo_s
        if last is None or self.deadline_s <= 0.0 or now_s - last <= self.deadline_s:
            return False
        self.go_safe("rpdo_deadline")
        self.emcy.signal(EMCY_RPDO_TIMEOUT)
        return True

    def check_consumer(self, now_s: float) -> bool:
        """The rig's heartbeat (0x1016); True when it was lost just now."""
        if self.nmt.stopped or not self.consumer.expired(now_s):
            return False
        self.lose_rig()
        return True

    def lose_rig(self) -> None:
        """The rig is gone (its heartbeat lost): safe position, EMCY 0x8130, then 0x1029:01's NMT state."""
        self.go_safe("heartbeat")
        self.emcy.signal(EMCY_HEARTBEAT_ERROR)
        self.nmt.communication_error(int(self.dictionary.value(0x1029, 1)))
        self.on_state_change()


# The emulator's counterpart of each driver of drivers.catalogue (its `emulated_by`): what impersonates
# a device of that driver on the bus. tests/drivers/test_catalogue.py checks every row has one.
COUNTERPARTS: dict[str, type[EmulatedDevice]] = {
    "encoder": EncoderDevice,
    "pressure_transmitters": PressureDevice,
    "valve_amplifier": ValveDevice,
}
