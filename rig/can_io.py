"""The rig's devices over CAN, behind the same RigIO as the simulated rig.

CanRig is given its devices (rig.can_devices: which driver from the config) and
only sequences them. Configure: open the bus (any python-can transport; it
receives only the devices' ids), NMT pre-operational, SDO bring-up of every
CANopen device (write and read back heartbeat times, RPDO deadline,
transmission types; check the device type), then boot-up of the rig's
heartbeat, NMT start and each device's operational heartbeat. Each cycle:
SYNC, then collect the answers that echo its counter (or give up at the wait
deadline; an answer to one of the last few SYNCs that came late is taken then,
with how old it is), setpoint(s) out. While armed, a cycle that sent no setpoint (the
loop waiting for fresh sensors) repeats the hold setpoint after its SYNC, so
the valves' RPDO deadline never sees the loop's own pauses.

The heartbeats (the rig's own and its watch of the devices') run on the loop's
clock: wall time in real time, one period per cycle in lockstep, as the
emulator's watchdogs do there, so no heartbeat verdict depends on how fast the
machine computes. Lockstep waits for every answer; a peer silent for
lockstep_wait_s of wall time ends the run (never a hang).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import can

from controllers.types import ValveLayout
from drivers.bringup import BringUpError, BringUpReport, bring_up, sdo_network
from drivers.bus import BusPort, accept_only, open_bus
from drivers.catalogue import VALVE_ROLES, roles_for
from drivers.devices import (
    EmcyMonitor,
    EStopListener,
    HeartbeatMonitor,
    HeartbeatProducer,
    NmtMaster,
    SyncProducer,
    Valve,
)
from drivers.health import BusHealth
from drivers.other_master import listen_for_master, master_frame_names
from drivers.protocol import CanProtocol, NmtState, frame_bits_worst_case
from drivers.router import FrameRouter
from logs.record import CanFrame
from rig.can_devices import RigDevices
from rig.clock import Clock
from rig.rig_io import BusInUseError, DeviceReport, RigIOError, Sample

NAN = math.nan
# An answer may come after its own cycle's wait (a loaded bus, a late device, a late cycle). Up to this
# many SYNCs old it is still new information: taken by a later cycle, at its SYNC's time (its counter
# says when it was sampled), so a wait missed by a fraction of a millisecond does not leave the loop
# blind for a cycle. Older ones are never used, and safety.stale_cycles counts the cycles without one.
ANSWER_LAG_SYNCS = 3


@dataclass(frozen=True)
class CanRigSettings:
    bus: Mapping[str, Any]                 # python-can keywords (interface, channel, bitrate, ...)
    layout: ValveLayout
    encoder_zero_counts: int = 0
    heartbeat_timeout_s: float = 0.3
    heartbeat_period_s: float = 0.1
    boot_timeout_s: float = 3.0            # devices must heartbeat within this after NMT start
    lockstep: bool = False
    # Lockstep: how long (wall time) a cycle waits for its answers before the devices count as silent and
    # the run ends. Only a guard against a dead or stalled peer: lockstep answers every SYNC, however late.
    lockstep_wait_s: float = 10.0
    log_frames: bool = True
    sdo_timeout_s: float = 0.3
    master_listen_s: float = 0.0           # listen this long for another master before sending anything (0: don't)
    period_s: float = 1.0e-3               # the loop's period (the bus load's window counts cycles)
    max_bus_load: float | None = None      # trip above this fraction of the bit rate over a window (None: never)
    bus_load_window_s: float = 0.1


# Ids 0x000..0x07F (NMT, the e-stop, and what outranks SYNC on a real bus) reach the rig whoever sends
# them: a babbling node there is counted (the router's unknown ids) and weighs in the bus load.
HIGH_PRIORITY_IDS = (0x000, 0x780)


def refuse_another_master(bus: can.BusABC, protocol: CanProtocol, device_nodes: list[int], listen_s: float,
                          bus_name: str) -> None:
    """Listen listen_s (0: not at all) sending nothing; BusInUseError naming what was heard. The bus's
    receive filters are left for the caller to set."""
    if listen_s <= 0:
        return
    heard = listen_for_master(bus, master_frame_names(protocol, device_nodes), listen_s)
    if heard is not None:
        raise BusInUseError(f"{heard} on {bus_name}")


class CanRig:
    def __init__(self, protocol: CanProtocol, settings: CanRigSettings, devices: RigDevices,
                 clock: Clock | None = None) -> None:
        """clock: the loop's (the heartbeats' time base); None: the wall clock (perf_counter)."""
        self.protocol = protocol
        self._now: Callable[[], float] = clock.now if clock is not None else time.perf_counter
        self.settings = settings
        self.devices = devices
        self.encoder = devices.encoder
        self.pressures = devices.pressures
        self.valves = list(devices.valves)
        self.valve_count = len(self.valves)
        if self.valve_count != settings.layout.valve_count:
            raise ValueError(f"layout {settings.layout.value} needs {settings.layout.valve_count} valve(s), "
                             f"given {self.valve_count}")
        self.notes = devices.notes
        self.bringup: BringUpReport | None = None
        self.health = BusHealth()
        self.router = FrameRouter(protocol, self.health)
        self._port: BusPort | None = None
        self._frames: list[CanFrame] = []
        self._bits = 0
        self._bits_since = time.perf_counter()
        self._counter = 0
        self._sync_s = 0.0                           # when this cycle's SYNC went out (the loop's deadline)
        self._recent_syncs: deque[tuple[int, float]] = deque(maxlen=ANSWER_LAG_SYNCS + 1)   # (counter, sent)
        self._taken_sync_s: dict[str, float] = {}    # device -> the SYNC time of the last answer taken
        # time.time() base of msg.timestamp -> the loop's perf_counter base
        self._wall_to_perf = time.time() - time.perf_counter()
        self._safe_sent = False
        self._armed = False
        self._listened = False          # for another master, on this bus (refuse_another_master)
        self._window_cycles = max(1, round(settings.bus_load_window_s / settings.period_s))
        self._cycles_in_window = 0
        self._bits_at_window = 0
        # The window's bits. Lockstep leaves out heartbeats: they keep a wall-time pace (a lockstep run
        # slower than real time has many per model second), where every other frame keeps the SYNCs'.
        self._window_bits = 0
        self._window_skips = range(0x701, 0x780) if settings.lockstep else range(0)
        self._window_started_s = time.perf_counter()
        self.peak_bus_load = 0.0        # the highest load of a whole window (per model time in lockstep)
        self._setpoint_sent = False     # this cycle sent its setpoints (else the next trigger() sends the hold)

    # ------------------------------------------------------------ bring-up

    def open(self) -> None:
        """Open the bus (BusOpenError: a config the bus refuses); `rig run` does it before the loop starts.

        The bus receives only the devices' ids, the e-stop, the SDO replies and the high-priority ids
        (kernel filters on SocketCAN).
        """
        if self._port is None:
            self._port = BusPort(open_bus(dict(self.settings.bus)), own_ids=self.protocol.rig_tx_ids(self.settings.layout),
                                 health=self.health)
            self._accept_ours()

    def _accept_ours(self) -> None:
        protocol, s = self.protocol, self.settings
        sdo_replies = {0x580 + spec.node_id for spec in self.devices.sdo_specs}
        accept = protocol.device_tx_ids(s.layout) | {protocol.ids.estop} | sdo_replies
        accept_only(self._bus_port().bus, accept, [HIGH_PRIORITY_IDS])

    def refuse_another_master(self) -> None:
        """Listen for another master before the first frame of ours (BusInUseError, the bus closed again
        with nothing sent: make_safe and close then have no bus to send on). configure() does it unless
        done already: `rig run` does it before it claims real time, so that a refused second master never
        competes at SCHED_FIFO with the loop of the run going on."""
        if self._listened:
            return
        self.open()
        port = self._bus_port()
        device_nodes = [getattr(self.protocol.node_ids, role) for role in self.devices.by_role()]
        try:
            refuse_another_master(port.bus, self.protocol, device_nodes, self.settings.master_listen_s,
                                  self._bus_name())
        except BusInUseError:
            self._port = None
            port.close()
            raise
        self._listened = True
        self._accept_ours()

    def configure(self, now_s: float) -> None:
        protocol, s = self.protocol, self.settings
        self.refuse_another_master()
        sink = self._send_frame
        self.device_roles = roles_for(self.valve_count)
        self.heartbeats = HeartbeatMonitor(protocol, dict.fromkeys(self.device_roles, s.heartbeat_timeout_s),
                                           clock=self._now)
        self.emcy = EmcyMonitor(protocol, self.device_roles)
        self.estop = EStopListener(protocol)
        self.router.attach(self.encoder, self.pressures, *self.valves, self.heartbeats, self.emcy, self.estop)
        self.router.tap = self._tap
        self.sync = SyncProducer(protocol, sink)
        self._match_answers_by_arrival()
        self.nmt = NmtMaster(protocol, sink)
        self.heartbeat = HeartbeatProducer(protocol, sink, role="rig", period_s=s.heartbeat_period_s,
                                           clock=self._now)
        self._bring_up()
        self.heartbeat.boot_up()
        self.heartbeat.state = NmtState.OPERATIONAL
        self.nmt.start()
        self._wait_for_devices()

    def _match_answers_by_arrival(self) -> None:
        """Devices without the SYNC-counter byte: their frames answer the last SYNC sent before they arrived."""
        for role, device in self.devices.by_role().items():
            if role in self.devices.without_counter:
                device.counter_by_arrival = self.sync.counter_at
                for frame_id in device.subscriptions():
                    self.router.accept_without_counter(frame_id)

    def _bring_up(self) -> None:
        """CiA 302-style: every node pre-operational, then each CANopen device configured over SDO."""
        specs = self.devices.sdo_specs
        if not specs:
            return
        for spec in specs:
            self.nmt.enter_pre_operational(spec.node_id)
        try:
            with sdo_network(self._bus_port().bus, sent=self._tap_sent, received=self._tap) as network:
                self.bringup = bring_up(network, specs, self._peer_wait(self.settings.sdo_timeout_s))
        except BringUpError as error:
            raise RigIOError(f"bring-up on {self._bus_name()}: {error}") from None

    def _wait_for_devices(self) -> None:
        boot_timeout = self._peer_wait(self.settings.boot_timeout_s)
        deadline = time.perf_counter() + boot_timeout
        self.heartbeats.start()
        while time.perf_counter() < deadline:
            self.heartbeat.tick()
            self.router.receive_until(self._bus_port(), min(deadline, time.perf_counter() + 0.02), clock=time.perf_counter)
            if all(self._operational(role) for role in self.device_roles):
                return   # the bring-up's frames (NMT, SDO, boot-up, heartbeats) go into the first cycle's record
        silent = [f"{role} (node {getattr(self.protocol.node_ids, role):#04x})"
                  for role in self.device_roles if not self._operational(role)]
        raise RigIOError(
            f"no operational heartbeat within {boot_timeout:g} s from: {', '.join(silent)} "
            f"on {self._bus_name()}"
        )

    def _peer_wait(self, timeout_s: float) -> float:
        """A bring-up wait (SDO answer, operational heartbeat): in lockstep only a guard against a dead
        peer, as long as the cycle's (an emulator without real-time priority on a loaded machine answered
        an SDO after more than 0.3 s, and the heartbeat_silence case failed at bring-up)."""
        return max(timeout_s, self.settings.lockstep_wait_s) if self.settings.lockstep else timeout_s

    def _operational(self, role: str) -> bool:
        return self.heartbeats.status(role).state == NmtState.OPERATIONAL

    def reset_faults(self, confirm_s: float = 0.02) -> list[str]:
        """Control word fault reset (enable cleared) on every valve; returns the valves that had a fault.

        A valve latches its safe position after a lost rig heartbeat, a missed RPDO deadline, an
        out-of-range setpoint or an e-stop (a second run against a running emulator finds it so);
        call this before arm(). A fresh rig process has no valve status yet (it comes with SYNCs),
        so a latched fault shows as the EMCY error reset (CiA 301: code 0 when an error clears)
        heard within confirm_s of the reset.
        """
        faulted = set()
        for valve in self.valves:
            status = valve.read()
            if status is not None and status.fault:
                faulted.add("AB"[valve.valve_index])
            self._send_frame(valve.setpoint_frame(0.0, enable=False, fault_reset=True))
        if self._port is not None and confirm_s > 0:
            self.emcy.pop_events()
            self.router.receive_until(self._port, time.perf_counter() + confirm_s, clock=time.perf_counter)
            for event in self.emcy.pop_events():
                if event.is_reset and event.role in VALVE_ROLES:
                    faulted.add("AB"[VALVE_ROLES.index(event.role)])
        return sorted(faulted)

    def arm(self, now_s: float) -> None:
        for valve in self.valves:
            self._send_frame(valve.setpoint_frame(0.0, enable=True))
        self._armed = True
        self._setpoint_sent = True
        self._safe_sent = False
        self._cycles_in_window, self._bits_at_window, self._window_started_s = 0, self._window_bits, time.perf_counter()

    # ------------------------------------------------------------ each cycle

    def trigger(self, cycle: int, now_s: float) -> None:
        self.heartbeat.tick()
        if self._armed and not self._setpoint_sent:
            # The last cycle sent no setpoint (arming waits for fresh sensors): the hold goes in its
            # place, before this SYNC, so the valves' RPDO deadline never sees the loop's own pauses
            # and every SYNC still follows exactly one setpoint per valve.
            self._send_hold()
        self._setpoint_sent = False
        self._counter = self.sync.send()
        self._sync_s = now_s
        self._recent_syncs.append((self._counter, now_s))
        self._cycles_in_window += 1

    def _send_hold(self) -> None:
        for valve in self.valves:
            self._send_frame(valve.setpoint_frame(0.0, enable=True))

    def collect(self, cycle: int, wait_until_s: float) -> Sample:
        counter = self._counter
        encoder, pressures = self.encoder, self.pressures
        due_valves = [v for v in self.valves if self.protocol.due_on_sync(v.status_message, counter)]
        expected = 2 + len(due_valves)

        def answered() -> bool:
            return encoder.fresh(counter) and pressures.fresh(counter) and all(v.fresh(counter) for v in due_valves)

        lockstep = self.settings.lockstep
        # Lockstep: every answer, or a device saying why it may not answer (the cycle trips on that).
        done = (lambda: answered() or self._trip_pending()) if lockstep else answered
        deadline = time.perf_counter() + self.settings.lockstep_wait_s if lockstep else wait_until_s
        self.router.receive_until(self._bus_port(), deadline, done, clock=time.perf_counter)
        received = encoder.fresh(counter) + pressures.fresh(counter) + sum(v.fresh(counter) for v in due_valves)
        if lockstep and received < expected and not self._trip_pending():
            raise RigIOError(self._silence(counter, due_valves))
        enc, press = encoder.read(), pressures.read()
        position_sync_s = self._take(enc, "encoder")
        fresh_position = position_sync_s is not None
        fresh_pressure = self._take(press, "pressures") is not None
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
            position_lag_s=self._sync_s - position_sync_s if position_sync_s is not None else 0.0,
            frames_received=received,
            frames_missing=expected - received,
            frames=self._take_frames(),
        )
        return sample

    def _trip_pending(self) -> bool:
        """An EMCY or an e-stop frame arrived: fault() trips this cycle, whatever did not answer."""
        return bool(self.emcy.active) or self.estop.triggered

    def _silence(self, counter: int, due_valves: list[Valve]) -> str:
        missing = [name for name, fresh in (("encoder", self.encoder.fresh(counter)),
                                            ("pressures", self.pressures.fresh(counter)),
                                            *((f"valve {'AB'[v.valve_index]}", v.fresh(counter)) for v in due_valves))
                   if not fresh]
        return (f"peer silent: no answer from {', '.join(missing)} to SYNC {counter} within "
                f"{self.settings.lockstep_wait_s:g} s of wall time (lockstep waits for every answer: the "
                f"emulator stopped, stalled, or drops frames, which only a real-time run rides out)")

    def _sent_s(self, counter: int) -> float | None:
        """When the SYNC with this counter went out, if it is one of the last ANSWER_LAG_SYNCS + 1."""
        for sent_counter, sent_s in self._recent_syncs:
            if sent_counter == counter:
                return sent_s
        return None

    def _take(self, measurement, device: str) -> float | None:
        """The SYNC time of an answer to one of the last ANSWER_LAG_SYNCS + 1 SYNCs newer than the last
        one taken (None: nothing new). One that came after its own cycle's wait is taken by a later cycle
        (counted missing in its own, not stale): the estimation puts it at its SYNC's time."""
        if measurement is None:
            return None
        sent = self._sent_s(measurement.sync_counter)
        if sent is None or sent <= self._taken_sync_s.get(device, -math.inf):
            return None
        self._taken_sync_s[device] = sent
        return sent

    def send(self, spool_m: tuple[float, ...], now_s: float) -> None:
        for valve, u in zip(self.valves, spool_m, strict=True):
            self._send_frame(valve.setpoint_frame(u, enable=True))
        self._setpoint_sent = True

    def fault(self, now_s: float) -> str | None:
        estop = self.estop.event if self.estop.triggered else None
        if estop is not None:
            return f"e-stop frame from node {estop.source_node:#04x} (reason {estop.reason})"
        if self.emcy.active:
            role, emcy = next(iter(self.emcy.active.items()))
            return f"EMCY from {role} (node {emcy.node_id:#04x}): error code {emcy.error_code:#06x}"
        for fault in self.heartbeats.check():
            return f"heartbeat of {fault.role} (node {fault.node_id:#04x}) {fault.kind} for {fault.age_s:.3f} s"
        overload = self._bus_overloaded()
        if overload is not None:
            return overload
        for valve in self.valves:
            status = valve.read()
            if status is not None and (status.fault or status.safe_position):
                name = "AB"[valve.valve_index]
                return f"valve {name} reports {'fault' if status.fault else 'safe position'} (status {status.status:#04x})"
        return None

    def _bus_overloaded(self) -> str | None:
        """Each window of cycles (asked once a cycle; trigger() counts them): the bus load over it, a trip
        line above the limit.

        In lockstep the window is its cycles' model time, so a babble sent per SYNC weighs the same however
        fast the machine runs."""
        if self._cycles_in_window < self._window_cycles:
            return None
        s = self.settings
        now = time.perf_counter()
        # Lockstep: the window's model time. Real time: its wall time (skipped slots make fewer cycles of it).
        window_s = self._cycles_in_window * s.period_s if s.lockstep else now - self._window_started_s
        self._window_started_s = now
        bits, self._bits_at_window, self._cycles_in_window = self._window_bits - self._bits_at_window, self._window_bits, 0
        load = bits / (window_s * (s.bus.get("bitrate") or self.protocol.bitrate))
        self.peak_bus_load = max(self.peak_bus_load, load)
        if s.max_bus_load is None or load <= s.max_bus_load:
            return None
        health = self.health
        foreign = f"; {health.unknown_id} frames of ids none of ours so far (last {health.last_unknown_id:#05x})" \
            if health.unknown_id else ""
        return f"bus load {load:.0%} over {window_s:.2f} s is above safety.max_bus_load ({s.max_bus_load:.0%}){foreign}"

    def make_safe(self) -> None:
        """Setpoint 0 with the amplifier disabled, on every valve; never raises."""
        self._armed = False
        if self._port is None:
            return
        for valve in self.valves:
            try:
                self._send_frame(valve.setpoint_frame(0.0, enable=False))
            except Exception:  # noqa: BLE001 - the safe path must reach every valve
                self.health.send_errors += 1
        self._safe_sent = True

    def close(self) -> DeviceReport:
        report = DeviceReport(frames_bad=self.health.frames_bad, bus_load=self.bus_load(), peak_bus_load=self.peak_bus_load,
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
        bits = frame_bits_worst_case(len(msg.data))
        self._bits += bits
        if msg.arbitration_id not in self._window_skips:
            self._window_bits += bits
        if self.settings.log_frames:
            self._frames.append(CanFrame(time.time(), msg.arbitration_id, bytes(msg.data), is_rx=False))
        return ok

    def _tap_sent(self, msg: can.Message) -> None:
        """A frame the SDO client sent during bring-up."""
        self._bits += frame_bits_worst_case(len(msg.data))
        if self.settings.log_frames:
            self._frames.append(CanFrame(msg.timestamp, msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                                         is_rx=False, is_remote_frame=msg.is_remote_frame))

    def _tap(self, msg: can.Message) -> None:
        bits = frame_bits_worst_case(len(msg.data))
        self._bits += bits
        if msg.arbitration_id not in self._window_skips:
            self._window_bits += bits
        if self.settings.log_frames:
            self._frames.append(CanFrame(msg.timestamp, msg.arbitration_id, bytes(msg.data),
                                         msg.is_extended_id, msg.is_error_frame, True, msg.is_remote_frame))

    def take_frames(self) -> list[CanFrame]:
        """Frames sent and received since the last cycle's collect (the safe command's, at the end)."""
        return self._take_frames()

    def _take_frames(self) -> list[CanFrame]:
        frames, self._frames = self._frames, []
        return frames

    def _bus_name(self) -> str:
        bus = self.settings.bus
        return f"{bus.get('interface', 'default interface')} {bus.get('channel', '')}".strip()

