"""The rig's devices over CAN, behind the same RigIO as the simulated rig.

Configure: open the bus (any python-can transport), NMT-start the nodes and
wait for each device's heartbeat. Each cycle: SYNC, then collect the answers
that echo its counter (or give up at the wait deadline), setpoint(s) out.
Device logic lives in drivers/; this module only sequences it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import can

from controllers.types import ValveLayout
from drivers.bus import BusPort, open_bus
from drivers.devices import (
    EmcyMonitor,
    Encoder,
    EStopListener,
    HeartbeatMonitor,
    HeartbeatProducer,
    NmtMaster,
    PressureSensors,
    SyncProducer,
    ValveAmplifier,
)
from drivers.health import BusHealth
from drivers.protocol import CanProtocol, NmtState, frame_bits_worst_case
from drivers.router import FrameRouter
from logs.record import CanFrame
from rig.rig_io import DeviceReport, RigIOError, Sample

NAN = math.nan
_VALVE_ROLES = ("valve_a", "valve_b")


@dataclass(frozen=True)
class CanRigSettings:
    bus: Mapping[str, Any]                 # python-can keywords (interface, channel, bitrate, ...)
    layout: ValveLayout
    encoder_zero_counts: int = 0
    heartbeat_timeout_s: float = 0.3
    heartbeat_period_s: float = 0.1
    boot_timeout_s: float = 3.0            # devices must heartbeat within this after NMT start
    lockstep: bool = False
    lockstep_wait_s: float = 1.0           # lockstep: how long a cycle waits for its answers
    log_frames: bool = True


class CanRig:
    def __init__(self, protocol: CanProtocol, settings: CanRigSettings) -> None:
        self.protocol = protocol
        self.settings = settings
        self.valve_count = settings.layout.valve_count
        self.health = BusHealth()
        self.router = FrameRouter(protocol, self.health)
        self._port: BusPort | None = None
        self._frames: list[CanFrame] = []
        self._bits = 0
        self._bits_since = time.perf_counter()
        self._counter = 0
        self._previous_counter = 0
        self._used: dict[str, int] = {}
        # time.time() base of msg.timestamp -> the loop's perf_counter base
        self._wall_to_perf = time.time() - time.perf_counter()
        self._safe_sent = False

    # ------------------------------------------------------------ bring-up

    def open(self) -> None:
        """Open the bus (BusOpenError: a config the bus refuses); `rig run` does it before the loop starts."""
        if self._port is None:
            bus = open_bus(dict(self.settings.bus))
            self._port = BusPort(bus, own_ids=self.protocol.rig_tx_ids(self.settings.layout), health=self.health)

    def configure(self, now_s: float) -> None:
        protocol, s = self.protocol, self.settings
        self.open()
        sink = self._send_frame
        resolution = protocol.encoder_resolution_m
        self.encoder = Encoder(protocol, resolution_m=resolution, zero_offset_m=s.encoder_zero_counts * resolution)
        self.pressures = PressureSensors(protocol)
        self.valves = [ValveAmplifier(protocol, sink, i) for i in range(self.valve_count)]
        self.device_roles = ("encoder", "pressures") + _VALVE_ROLES[: self.valve_count]
        self.heartbeats = HeartbeatMonitor(protocol, dict.fromkeys(self.device_roles, s.heartbeat_timeout_s),
                                           clock=time.perf_counter)
        self.emcy = EmcyMonitor(protocol, self.device_roles)
        self.estop = EStopListener(protocol)
        self.router.attach(self.encoder, self.pressures, *self.valves, self.heartbeats, self.emcy, self.estop)
        self.router.tap = self._tap
        self.sync = SyncProducer(protocol, sink)
        self.nmt = NmtMaster(protocol, sink)
        self.heartbeat = HeartbeatProducer(protocol, sink, role="rig", period_s=s.heartbeat_period_s,
                                           clock=time.perf_counter)
        self.heartbeat.boot_up()
        self.heartbeat.state = NmtState.OPERATIONAL
        self.nmt.start()
        self._wait_for_devices()

    def _wait_for_devices(self) -> None:
        deadline = time.perf_counter() + self.settings.boot_timeout_s
        self.heartbeats.start()
        while time.perf_counter() < deadline:
            self.heartbeat.tick()
            self.router.receive_until(self._bus_port(), min(deadline, time.perf_counter() + 0.02), clock=time.perf_counter)
            if all(self._operational(role) for role in self.device_roles):
                self._frames.clear()
                return
        silent = [f"{role} (node {getattr(self.protocol.node_ids, role):#04x})"
                  for role in self.device_roles if not self._operational(role)]
        raise RigIOError(
            f"no operational heartbeat within {self.settings.boot_timeout_s:g} s from: {', '.join(silent)} "
            f"on {self._bus_name()}"
        )

    def _operational(self, role: str) -> bool:
        return self.heartbeats.status(role).state == NmtState.OPERATIONAL

    def reset_faults(self, confirm_s: float = 0.02) -> list[str]:
        """Control word fault reset (enable cleared) on every valve; returns the valves that had a fault.

        A valve latches its safe position after a lost rig heartbeat, an RPDO deadline or an e-stop
        (a second run against a running emulator finds it so); call this before arm(). A fresh rig
        process has no valve status yet (it comes with SYNCs), so a latched fault shows as the EMCY
        error reset (CiA 301: code 0 when an error clears) heard within confirm_s of the reset.
        """
        faulted = set()
        for valve in getattr(self, "valves", []):
            status = valve.read()
            if status is not None and status.fault:
                faulted.add("AB"[valve.valve_index])
            valve.fault_reset()
        if self._port is not None and confirm_s > 0:
            self.emcy.pop_events()
            self.router.receive_until(self._port, time.perf_counter() + confirm_s, clock=time.perf_counter)
            for event in self.emcy.pop_events():
                if event.is_reset and event.role in _VALVE_ROLES:
                    faulted.add("AB"[_VALVE_ROLES.index(event.role)])
        return sorted(faulted)

    def arm(self, now_s: float) -> None:
        for valve in self.valves:
            valve.send_setpoint(0.0, enable=True)
        self._safe_sent = False

    # ------------------------------------------------------------ each cycle

    def trigger(self, cycle: int, now_s: float) -> None:
        self.heartbeat.tick()
        self._previous_counter = self._counter
        self._counter = self.sync.send()

    def collect(self, cycle: int, wait_until_s: float) -> Sample:
        counter = self._counter
        encoder, pressures = self.encoder, self.pressures
        due_valves = [v for v in self.valves if self.protocol.due_on_sync(_status_name(v.valve_index), counter)]
        expected = 2 + len(due_valves)

        def answered() -> bool:
            return encoder.fresh(counter) and pressures.fresh(counter) and all(v.fresh(counter) for v in due_valves)

        deadline = time.perf_counter() + self.settings.lockstep_wait_s if self.settings.lockstep else wait_until_s
        self.router.receive_until(self._bus_port(), deadline, answered, clock=time.perf_counter)
        received = encoder.fresh(counter) + pressures.fresh(counter) + sum(v.fresh(counter) for v in due_valves)
        enc, press = encoder.read(), pressures.read()
        fresh_position = self._new_enough(enc, "encoder")
        fresh_pressure = self._new_enough(press, "pressures")
        offset = self._wall_to_perf
        statuses = [v.read() for v in self.valves]
        valve_times = [status.timestamp_s - offset for status in statuses if status is not None]
        sample = Sample(
            position_m=enc.position_m if enc else NAN,
            pressure_a_pa=press.pressure_a_pa if press else NAN,
            pressure_b_pa=press.pressure_b_pa if press else NAN,
            pressure_supply_pa=press.supply_pa if press else NAN,
            spool_actual_m=tuple(status.spool_actual_m if status else NAN for status in statuses),
            position_time_s=enc.timestamp_s - offset if enc else NAN,
            pressure_time_s=press.timestamp_s - offset if press else NAN,
            valve_time_s=min(valve_times) if valve_times else NAN,
            fresh_position=fresh_position,
            fresh_pressure=fresh_pressure,
            frames_received=received,
            frames_missing=expected - received,
            frames=self._take_frames(),
        )
        return sample

    def _new_enough(self, measurement, device: str) -> bool:
        """This cycle's answer, or last cycle's arriving late and not used yet (counted missing, not stale)."""
        if measurement is None:
            return False
        counter = measurement.sync_counter
        if counter == self._counter or (counter == self._previous_counter and self._used.get(device) != counter):
            self._used[device] = counter
            return True
        return False

    def send(self, spool_m: tuple[float, ...], now_s: float) -> None:
        for valve, u in zip(self.valves, spool_m, strict=True):
            valve.send_setpoint(u, enable=True)

    def fault(self, now_s: float) -> str | None:
        estop = self.estop.event if self.estop.triggered else None
        if estop is not None:
            return f"e-stop frame from node {estop.source_node:#04x} (reason {estop.reason})"
        if self.emcy.active:
            role, emcy = next(iter(self.emcy.active.items()))
            return f"EMCY from {role} (node {emcy.node_id:#04x}): error code {emcy.error_code:#06x}"
        for fault in self.heartbeats.check():
            return f"heartbeat of {fault.role} (node {fault.node_id:#04x}) {fault.kind} for {fault.age_s:.3f} s"
        for valve in self.valves:
            status = valve.read()
            if status is not None and (status.fault or status.safe_position):
                name = "AB"[valve.valve_index]
                return f"valve {name} reports {'fault' if status.fault else 'safe position'} (status {status.status:#04x})"
        return None

    def make_safe(self) -> None:
        """Setpoint 0 with the amplifier disabled, on every valve; never raises."""
        if self._port is None:
            return
        for valve in getattr(self, "valves", []):
            try:
                valve.disable()
            except Exception:  # noqa: BLE001 - the safe path must reach every valve
                self.health.send_errors += 1
        self._safe_sent = True

    def close(self) -> DeviceReport:
        report = DeviceReport(frames_bad=self.health.frames_bad, bus_load=self.bus_load(),
                              details={k: v for k, v in self.health.as_dict().items() if isinstance(v, int)})
        if self._port is not None:
            try:
                self.nmt.enter_pre_operational()
            except Exception:  # noqa: BLE001
                pass
            self._port.close()
            self._port = None
        return report

    # ------------------------------------------------------------ frames

    def _bus_port(self) -> BusPort:
        if self._port is None:
            raise RigIOError("the bus is not open (configure first)")
        return self._port

    def bus_load(self) -> float:
        elapsed = time.perf_counter() - self._bits_since
        bitrate = self.settings.bus.get("bitrate") or self.protocol.bitrate
        return self._bits / (elapsed * bitrate) if elapsed > 0 else NAN

    def _send_frame(self, msg: can.Message) -> bool:
        ok = self._port.send(msg) if self._port is not None else False
        self._bits += frame_bits_worst_case(len(msg.data))
        if self.settings.log_frames:
            self._frames.append(CanFrame(time.time(), msg.arbitration_id, bytes(msg.data), is_rx=False))
        return ok

    def _tap(self, msg: can.Message) -> None:
        self._bits += frame_bits_worst_case(len(msg.data))
        if self.settings.log_frames:
            self._frames.append(CanFrame(msg.timestamp, msg.arbitration_id, bytes(msg.data),
                                         msg.is_extended_id, msg.is_error_frame))

    def take_frames(self) -> list[CanFrame]:
        """Frames sent and received since the last cycle's collect (the safe command's, at the end)."""
        return self._take_frames()

    def _take_frames(self) -> list[CanFrame]:
        frames, self._frames = self._frames, []
        return frames

    def _bus_name(self) -> str:
        bus = self.settings.bus
        return f"{bus.get('interface', 'default interface')} {bus.get('channel', '')}".strip()


def _status_name(valve_index: int) -> str:
    return ("ValveA_Status", "ValveB_Status")[valve_index]
