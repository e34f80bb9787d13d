"""The devices' side of the protocol, for the plant emulator that impersonates them.

Same CanProtocol, same generated codecs as the rig side: there is no second layout.
Encoders return ready can.Message objects; parse() turns the rig's frames
(SYNC, setpoints, NMT, the rig's heartbeat, e-stop) into small typed records.
"""

from __future__ import annotations

from dataclasses import dataclass

import can

from drivers.protocol import CanProtocol, ControlWord, NmtCommand, NmtState


@dataclass(frozen=True, slots=True)
class SyncFrame:
    counter: int
    timestamp_s: float


@dataclass(frozen=True, slots=True)
class SetpointFrame:
    valve_index: int          # 0: valve A, 1: valve B
    control_word: int
    setpoint_m: float
    timestamp_s: float

    @property
    def enable(self) -> bool:
        return bool(self.control_word & ControlWord.ENABLE)

    @property
    def fault_reset(self) -> bool:
        return bool(self.control_word & ControlWord.FAULT_RESET)


@dataclass(frozen=True, slots=True)
class NmtFrame:
    command: int
    node_id: int              # 0: all nodes

    def addresses(self, node_id: int) -> bool:
        return self.node_id in (0, node_id)


@dataclass(frozen=True, slots=True)
class HeartbeatFrame:
    role: str
    state: int
    timestamp_s: float


@dataclass(frozen=True, slots=True)
class EStopFrame:
    source_node: int
    reason: int
    timestamp_s: float


RigFrame = SyncFrame | SetpointFrame | NmtFrame | HeartbeatFrame | EStopFrame


class DeviceSide:
    """Frames the devices send, and the rig's frames as the devices read them."""

    def __init__(self, protocol: CanProtocol) -> None:
        self.protocol = protocol
        ids = protocol.ids
        self.encoder_resolution_m = protocol.encoder_resolution_m
        self._valve_of_setpoint = {frame_id: i for i, frame_id in enumerate(ids.valve_setpoint)}
        self._role_of_heartbeat = {frame_id: role for role, frame_id in ids.heartbeat.items()}
        self._sync, self._nmt, self._estop = ids.sync, ids.nmt, ids.estop
        for name, signals in _EXPECTED_SIGNALS.items():
            protocol.require_signals(name, signals)

    # -- what the devices send -------------------------------------------------------
    def encoder_position(self, counts: int, sync_counter: int) -> can.Message:
        return self.protocol.message("Encoder_Position", counts, sync_counter)

    def encoder_position_m(self, position_m: float, sync_counter: int, zero_offset_m: float = 0.0) -> can.Message:
        """The raw encoder's answer for a piston at position_m (counts = round((x + offset) / resolution))."""
        counts = round((position_m + zero_offset_m) / self.encoder_resolution_m)
        return self.encoder_position(counts, sync_counter)

    def pressures(self, pressure_a_pa: float, pressure_b_pa: float, supply_pa: float, sync_counter: int) -> can.Message:
        return self.protocol.message("Pressures", pressure_a_pa, pressure_b_pa, supply_pa, sync_counter)

    def valve_status(self, valve_index: int, status_word: int, spool_actual_m: float, sync_counter: int) -> can.Message:
        return self.protocol.message(_valve_prefix(valve_index) + "_Status", int(status_word), spool_actual_m, sync_counter)

    def heartbeat(self, role: str, state: NmtState | int) -> can.Message:
        return can.Message(
            arbitration_id=self.protocol.ids.heartbeat[role], data=bytes((int(state),)), is_extended_id=False,
        )

    def boot_up(self, role: str) -> can.Message:
        return self.heartbeat(role, NmtState.BOOT_UP)

    def emcy(self, role: str, error_code: int, error_register: int = 0, manufacturer_data: int = 0) -> can.Message:
        name = {"encoder": "EMCY_Encoder", "pressures": "EMCY_Pressures",
                "valve_a": "EMCY_ValveA", "valve_b": "EMCY_ValveB"}.get(role)
        if name is None:
            raise ValueError(f"no EMCY for node role {role!r}")
        return self.protocol.message(name, error_code, error_register, manufacturer_data)

    def estop(self, source_node: int, reason: int) -> can.Message:
        return self.protocol.message("EStop", source_node, int(reason))

    def due_on_sync(self, message_name: str, sync_counter: int) -> bool:
        """Whether a device answers this SYNC with the message (every Nth SYNC)."""
        return self.protocol.due_on_sync(message_name, sync_counter)

    # -- what the devices read ----------------------------------------------------
    def parse(self, msg: can.Message) -> RigFrame | None:
        """The rig's frame as a record; None for anything else (other devices' frames, bad DLC, ...)."""
        decoded = self.protocol.decode(msg)
        if decoded is None:
            return None
        _, values = decoded
        frame_id = msg.arbitration_id
        if frame_id == self._sync:
            return SyncFrame(int(values[0]), msg.timestamp)
        valve = self._valve_of_setpoint.get(frame_id)
        if valve is not None:
            return SetpointFrame(valve, int(values[0]), float(values[1]), msg.timestamp)
        if frame_id == self._nmt:
            return NmtFrame(int(values[0]), int(values[1]))
        if frame_id == self._estop:
            return EStopFrame(int(values[0]), int(values[1]), msg.timestamp)
        role = self._role_of_heartbeat.get(frame_id)
        if role is not None:
            return HeartbeatFrame(role, int(values[0]), msg.timestamp)
        return None


# parse() and the encoders above pass values in this order.
_EXPECTED_SIGNALS = {
    "SYNC": ("Counter",),
    "NMT": ("Command", "Node"),
    "EStop": ("SourceNode", "Reason"),
    "Encoder_Position": ("Position", "SyncCounter"),
    "Pressures": ("PressureA", "PressureB", "PressureSupply", "SyncCounter"),
    "ValveA_Setpoint": ("ControlWord", "Setpoint"),
    "ValveB_Setpoint": ("ControlWord", "Setpoint"),
    "ValveA_Status": ("StatusWord", "SpoolActual", "SyncCounter"),
    "ValveB_Status": ("StatusWord", "SpoolActual", "SyncCounter"),
    "EMCY_Encoder": ("ErrorCode", "ErrorRegister", "ManufacturerData"),
}


def _valve_prefix(valve_index: int) -> str:
    if valve_index not in (0, 1):
        raise ValueError(f"valve index must be 0 (valve A) or 1 (valve B), not {valve_index!r}")
    return "ValveA" if valve_index == 0 else "ValveB"


__all__ = [
    "DeviceSide", "SyncFrame", "SetpointFrame", "NmtFrame", "HeartbeatFrame", "EStopFrame", "RigFrame",
    "NmtCommand", "NmtState",
]
