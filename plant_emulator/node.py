"""The plant emulator's CAN node: one process impersonating the rig's devices.

It drives a `Plant` and a `SensorModel` (the physics lives there) and composes
one conformant CiA 301 slave per device (plant_emulator.node_devices: NMT,
heartbeat, EMCY, object dictionary from drivers/*.eds with canopen's SDO
server): the encoder, the pressure transmitters and one valve amplifier per
valve of the layout. The rest lives in its own module:

- node_time: when the model runs (from the first enable) and how far (real time, lockstep), and
  the time the devices' timers count (wall time; in lockstep one period per SYNC);
- node_nmt, node_heartbeat, node_emcy, node_sdo: the CiA 301 parts of a device;
- faults: what goes wrong and when (drop, latency, stuck sensors, silent heartbeats, a device
  bus-off, a babbling node).

Hot path (SYNC -> TPDOs): the answer is prepared when the valves' setpoints
arrive (model advanced to the next SYNC's time, sensors sampled, frames
filled), so a SYNC only stamps the counter into the ready frames and sends them
(no allocation of ours). A SYNC that finds nothing prepared (no setpoint since
the last one, or a state change since) samples on the spot. A SYNC with or
without counter byte is answered; one of another length gets EMCY 0x8240.

Receive: ids are looked up before anything else; a frame of another id is
counted as foreign and dropped before any decoding or model work (the bus also
gets python-can filters for these ids: kernel filters on SocketCAN).
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import can

from controllers.types import ValveLayout
from drivers import catalogue
from drivers.bus import BusPort
from drivers.catalogue import VALVE_ROLES
from drivers.device_side import DeviceSide
from drivers.eds import eds_path, load_od
from drivers.protocol import SYNC_COUNTER_MAX, CanProtocol, NmtCommand, NmtState, NodeIds
from plant_emulator.faults import FaultInjector, FaultParams
from plant_emulator.node_devices import (
    COUNTERPARTS,
    DeviceSettings,
    EmulatedDevice,
    EncoderDevice,
    PressureDevice,
    ValveDevice,
)
from plant_emulator.node_emcy import EMCY_ERROR_RESET, EMCY_HEARTBEAT_ERROR, EMCY_SYNC_LENGTH

__all__ = ["EMCY_ERROR_RESET", "EMCY_HEARTBEAT_ERROR", "EmulatorNode", "NodeParams", "NodeStats"]
from plant_emulator.node_time import ModelTime, TimerClock
from plant_emulator.plant import Plant
from plant_emulator.sensors import SensorModel, SensorReadings

Clock = Callable[[], float]

OPERATIONAL = NmtState.OPERATIONAL
STALE_SYNC_PERIODS = 2.0             # real time: a SYNC queued longer than this is not answered
# Lockstep: the valves' watchdogs count SYNCs, so a rig that stops sending them mid-run (killed, stalled)
# would never be noticed; this long of wall time without a frame from the rig, an enabled valve goes safe.
LOCKSTEP_SILENCE_S = 30.0


@dataclass(frozen=True, slots=True)
class NodeParams:
    """How the node behaves on the bus (the plant and sensors come as objects)."""

    layout: ValveLayout = ValveLayout.FIVE_PORT
    node_ids: NodeIds = field(default_factory=NodeIds)
    period_s: float = 1.0e-3              # lockstep: model time per SYNC; real time: the SYNC period expected
    lockstep: bool = False
    heartbeat_period_s: float = 0.1       # every device's 0x1017 at power-on
    rig_heartbeat_timeout_s: float = 0.3  # the valves' consumer heartbeat time for the rig (0x1016)
    rpdo_deadline_s: float = 0.0          # the valves' RPDO deadline at power-on (0x1400:05; 0 off, the rig sets it)
    idle_step_s: float = 1.0e-3           # real time: longest gap between model advances
    stale_sync_periods: float = STALE_SYNC_PERIODS   # real time: a SYNC queued longer is not answered (0: all are)
    lockstep_silence_s: float = LOCKSTEP_SILENCE_S    # lockstep: wall time without a rig frame before enabled valves go safe
    start_operational: bool = False       # False: CANopen boot (pre-operational until NMT start)
    faults: FaultParams = field(default_factory=FaultParams)
    eds: Mapping[str, str] = field(default_factory=dict)          # role -> EDS file (default: drivers/)
    emulated_by: Mapping[str, str] = field(default_factory=dict)  # role -> COUNTERPARTS key (default: catalogue's)
    without_sdo: frozenset[str] = frozenset()                      # roles that are DBC-only devices
    without_counter: frozenset[str] = frozenset()                  # roles whose TPDO has no SYNC-counter byte
    absent: frozenset[str] = frozenset()                           # roles nobody impersonates
    device_types: Mapping[str, int] = field(default_factory=dict)  # role -> 0x1000 reported instead

    def __post_init__(self) -> None:
        for name in ("period_s", "heartbeat_period_s", "rig_heartbeat_timeout_s", "idle_step_s", "lockstep_silence_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"NodeParams.{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.rpdo_deadline_s) and self.rpdo_deadline_s >= 0.0):
            raise ValueError(f"NodeParams.rpdo_deadline_s must be finite and >= 0, got {self.rpdo_deadline_s!r}")

    def roles(self) -> tuple[str, ...]:
        return tuple(role for role in catalogue.roles_for(self.layout.valve_count) if role not in self.absent)


@dataclass(slots=True)
class NodeStats:
    syncs_served: int = 0
    syncs_ignored: int = 0      # no device operational
    syncs_stale: int = 0        # real time: queued too long to be worth an answer
    syncs_prepared: int = 0     # answered from frames prepared at the setpoints
    frames_sent: int = 0
    frames_dropped: int = 0     # drop fault
    foreign: int = 0            # frames of ids no device listens to (dropped before decoding)
    setpoints: int = 0
    setpoints_ignored: int = 0  # valve not operational
    heartbeat_trips: int = 0    # valve made safe by the rig-heartbeat watchdog while enabled (per valve)
    heartbeat_ended_safe: int = 0   # the rig's heartbeat ended with the valve already disabled: the rig left
    deadline_trips: int = 0     # valve safe by the RPDO deadline (per valve)
    silence_trips: int = 0      # lockstep: valve safe after lockstep_silence_s of wall time without a rig frame (per valve)
    bus_off_lost: int = 0       # frames the bus-off device did not send, or did not hear
    babbled: int = 0            # frames of the babbling node sent


class EmulatorNode:
    """The devices of one rig on one bus port.

    Drive it with run() (a process's main loop), or step by step (tests):
    start(), then handle(msg) for each received frame and service() between.
    Every method takes an optional now_s in the clock's base (default: clock()).
    """

    def __init__(self, params: NodeParams, plant: Plant, sensors: SensorModel, port: BusPort,
                 clock: Clock = time.perf_counter) -> None:
        if plant.params.valve_count != params.layout.valve_count:
            raise ValueError(f"layout {params.layout.value} needs {params.layout.valve_count} valve(s), "
                             f"the plant has {plant.params.valve_count}")
        self.params = params
        self.plant = plant
        self.sensors = sensors
        self.port = port
        self.clock = clock
        self.protocol = CanProtocol(params.node_ids)
        self.side = DeviceSide(self.protocol)
        self.health = port.health
        self.stats = NodeStats()
        self.faults = FaultInjector(params.faults)
        self.time = ModelTime(plant, params.period_s, params.lockstep)
        self.timers = TimerClock(params.period_s, params.lockstep)
        self.devices: dict[str, EmulatedDevice] = {role: self._make_device(role) for role in params.roles()}
        self._device_tuple = tuple(self.devices.values())
        self.valves: list[ValveDevice] = [d for d in self.devices.values() if isinstance(d, ValveDevice)]
        encoder, pressures = self.devices.get("encoder"), self.devices.get("pressures")
        self.encoder = encoder if isinstance(encoder, EncoderDevice) else None
        self.pressures = pressures if isinstance(pressures, PressureDevice) else None
        self.roles = tuple(self.devices)
        self._handlers: dict[int, Callable[[can.Message], object]] = self._routes()
        self._started_s: float | None = None
        self._now_s = 0.0
        self._last_sync_t_s: float | None = None    # model time of the last SYNC answered
        self._advanced_for_next = False             # the plant is already at the next SYNC's model time
        self._frames_ready = False                  # the TPDOs hold a sample of the plant as it is now
        self._setpoints_pending = 0                 # valves' setpoints since the last SYNC
        self._readings: SensorReadings | None = None  # the last sensor sample, and the model time it shows
        self._readings_t = -1.0
        self._delayed: list[tuple[float, int, can.Message]] = []
        self._delayed_seq = 0
        self._off_bus: EmulatedDevice | None = None   # the device bus-off now (bus_off_after_s)
        self._off_until_s = math.inf                  # node clock: when it comes back
        self._babble = None if params.faults.babbling_id is None else can.Message(
            arbitration_id=params.faults.babbling_id, data=bytes(8), is_extended_id=False)

    # -- wiring ----------------------------------------------------------------------
    def _make_device(self, role: str) -> EmulatedDevice:
        p = self.params
        node_id = getattr(p.node_ids, role)
        path = Path(p.eds[role]) if role in p.eds else eds_path(role)
        settings = DeviceSettings(
            heartbeat_period_s=p.heartbeat_period_s, self_starting=p.start_operational,
            sdo=role not in p.without_sdo, device_type=p.device_types.get(role),
            tpdo_every=None, sync_counter=role not in p.without_counter, rig_node_id=p.node_ids.rig, rig_heartbeat_timeout_s=p.rig_heartbeat_timeout_s,
            rpdo_deadline_s=p.rpdo_deadline_s,
        )
        args = (role, node_id, self.protocol, self.side, load_od(path, node_id), settings, self._send)
        counterpart = COUNTERPARTS[p.emulated_by.get(role) or catalogue.driver(role, catalogue.default_driver(role)).emulated_by]
        if issubclass(counterpart, ValveDevice):
            return counterpart(*args, index=VALVE_ROLES.index(role), max_spool_m=self.plant.params.cylinder.max_spool_m)
        return counterpart(*args)

    def _routes(self) -> dict[int, Callable[[can.Message], object]]:
        ids = self.protocol.ids
        routes: dict[int, Callable[[can.Message], object]] = {
            ids.sync: self._on_sync, ids.nmt: self._on_nmt, ids.estop: self._on_estop,
            ids.heartbeat["rig"]: self._on_rig_heartbeat,
        }
        for valve in self.valves:
            routes[ids.valve_setpoint[valve.index]] = self._setpoint_handler(valve)
        for device in self.devices.values():
            if device.sdo is not None:
                routes[device.sdo.rx_id] = device.handle_sdo
        return routes

    def listened_ids(self) -> frozenset[int]:
        """Every id a device here takes (for the bus's receive filters)."""
        return frozenset(self._handlers)

    def _setpoint_handler(self, valve: ValveDevice) -> Callable[[can.Message], None]:
        return lambda msg: self._on_setpoint(valve, msg)

    # -- lifecycle ---------------------------------------------------------------------
    @property
    def started(self) -> bool:
        return self._started_s is not None

    def start(self, now_s: float | None = None) -> None:
        """Power on: every device boots (boot-up message); self-starting devices start the model clock."""
        now = self.clock() if now_s is None else now_s
        self._started_s = now
        self._now_s = now
        if self.params.start_operational:
            self.time.start(now)
        for device in self.devices.values():
            device.boot(self.timers.producer_s(now))

    @property
    def model_running(self) -> bool:
        return self.time.running

    @property
    def nmt_state(self) -> dict[str, int]:
        return {role: device.nmt.state for role, device in self.devices.items()}

    @property
    def emcy_sent(self) -> int:
        return sum(device.emcy.sent for device in self.devices.values())

    def elapsed_s(self, now_s: float | None = None) -> float:
        """Wall time since start()."""
        now = self.clock() if now_s is None else now_s
        return 0.0 if self._started_s is None else now - self._started_s

    def commands(self) -> tuple[float, ...]:
        sign = -1.0 if self.params.faults.reversed_valve else 1.0   # reversed: A and B swapped, the spool goes the other way
        return tuple(sign * valve.command_m for valve in self.valves) or (0.0,) * self.params.layout.valve_count

    def advance_to(self, now_s: float) -> None:
        """Real time: integrate the model up to wall time now_s with the valves' current commands."""
        if self.time.catch_up(now_s, self.commands()):
            self._frames_ready = False
            self._timed_faults()

    # -- events ---------------------------------------------------------------------------
    def handle(self, msg: can.Message, now_s: float | None = None) -> bool:
        """One received frame; True if a device here took it. Foreign ids cost one dict lookup."""
        handler = self._handlers.get(msg.arbitration_id)
        if handler is None or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            self._count_refused(msg)
            return False
        self._now_s = self.clock() if now_s is None else now_s
        self.timers.heard(self._now_s)
        if self._off_bus is not None and _addressed_to(msg, self._off_bus):
            self.stats.bus_off_lost += 1   # a bus-off controller hears nothing (its setpoints, SDO requests)
            return False
        handler(msg)
        return True

    def _count_refused(self, msg: can.Message) -> None:
        health = self.health
        if msg.is_error_frame:
            health.error_frames += 1
        elif msg.is_remote_frame:
            health.remote_frames += 1
        else:
            self.stats.foreign += 1
            health.unknown_id += 1
            health.last_unknown_id = msg.arbitration_id

    def poll(self, now_s: float | None = None, limit: int = 1000) -> int:
        """Handle every frame already queued on the port (no waiting); returns how many."""
        count = 0
        while count < limit:
            msg = self.port.recv(0.0)
            if msg is None:
                break
            self.handle(msg, now_s)
            count += 1
        return count

    def service(self, now_s: float | None = None) -> float:
        """Everything time-driven; returns when it next needs to run (clock base)."""
        now = self.clock() if now_s is None else now_s
        self._now_s = now
        if not self.params.lockstep:
            self.advance_to(now)
        if now >= self._off_until_s:
            self._back_on_bus(now)
        self._watch_valves(now)
        self._send_heartbeats(now)
        self._release_delayed(now)
        self._guard_silent_rig(now)
        if self._babble is not None:
            self._send_babble()
        wake = now + self.params.idle_step_s
        if self._delayed:
            wake = min(wake, self._delayed[0][0])
        if self.devices:
            beat = min(device.heartbeat.next_s for device in self.devices.values())
            wake = min(wake, self.timers.wall_until(beat, now))
        return wake

    def run(self, should_stop: Callable[[], bool] = lambda: False, duration_s: float | None = None) -> None:
        """The node's main loop until should_stop() or duration_s of wall time; never busy-spins."""
        if not self.started:
            self.start()
        end = math.inf if duration_s is None else self.clock() + duration_s
        port, clock, delayed = self.port, self.clock, self._delayed
        wake = self.service()
        while not should_stop():
            now = clock()
            if now >= end:
                break
            if now >= wake:
                if now - wake > self.params.idle_step_s:
                    # Held up: the frames that queued meanwhile come first (a setpoint waiting in the
                    # socket is no missed RPDO deadline). Not on every wake: a recv costs a system call.
                    self.poll()
                    now = clock()
                wake = self.service(now)
            errors = self.health.receive_errors
            msg = port.recv(max(0.0, min(wake, end) - clock()))
            if msg is not None:
                self.handle(msg)
                if delayed and delayed[0][0] < wake:   # a SYNC under the latency fault queued frames
                    wake = delayed[0][0]
            elif self.health.receive_errors != errors:
                time.sleep(self.params.idle_step_s)  # a failing bus returns at once: do not spin on it

    # -- SYNC: sample, or send what was prepared -------------------------------------------------
    def _on_sync(self, msg: can.Message) -> None:
        data = msg.data
        if len(data) > 1:
            self.health.wrong_dlc += 1
            self._emcy_all(EMCY_SYNC_LENGTH)
            return
        counter = data[0] if data else 0
        if data and not 1 <= counter <= SYNC_COUNTER_MAX:
            self.health.out_of_range += 1     # CiA 301: a SYNC counter runs 1..240
            return
        timers = self.timers
        timers.on_sync()
        if timers.ticks_on_sync:              # lockstep: this SYNC moved the timers' time on
            self._watch_valves(self._now_s)
            self._send_heartbeats(self._now_s)
        devices = self._device_tuple
        for device in devices:
            if device.nmt.state is OPERATIONAL:
                break
        else:
            self.stats.syncs_ignored += 1
            return
        stale = self.params.stale_sync_periods
        if stale and not self.params.lockstep and _queued_s(msg) > stale * self.params.period_s:
            # Held up (a stalled CPU) while SYNCs queued: answering each in turn would keep every
            # answer behind, and the rig takes an answer at most a few cycles late. Answer the newest.
            self.stats.syncs_stale += 1
            self._advanced_for_next = self._frames_ready = False
            return
        if self._advanced_for_next and self._frames_ready:
            self.stats.syncs_prepared += 1
        else:
            self._sample_for_sync(self._now_s)
        if self._babble is not None:
            self._send_babble()   # lockstep: the babble of this SYNC's model time (it outranks the TPDOs)
        devices = self._device_tuple   # without a device gone bus-off meanwhile
        self.stats.syncs_served += 1
        for device in devices:   # no allocation of ours from here to the sends
            if device.nmt.state is OPERATIONAL and device.schedule.due(counter):
                device.last_counter = counter
                self._emit(device.tpdo.stamp(counter))
        self._last_sync_t_s = self.plant.t_s
        self._advanced_for_next = self._frames_ready = False
        self._setpoints_pending = 0

    def _sample_for_sync(self, now: float) -> None:
        if not self._advanced_for_next:
            advanced = self.time.step_for_sync(self.commands()) if self.params.lockstep \
                else self.time.catch_up(now, self.commands())
            if advanced:
                self._timed_faults()
        if not self._frames_ready:
            self._fill_frames()

    def _prepare_next_answer(self) -> None:
        """All setpoints are in: advance to the next SYNC's model time and fill the TPDOs now."""
        if not self.time.running:
            return   # nothing moves before the first enable (and lockstep's first SYNC samples t = 0)
        if self.time.advance_for_next_sync(self._last_sync_t_s, self.commands()):
            self._timed_faults()
        self._advanced_for_next = True
        self._fill_frames()

    def _fill_frames(self) -> None:
        state = self.plant.state
        readings = self._readings
        if readings is None or self._readings_t != self.plant.t_s or not self.time.running:
            # One sensor sample per model instant: a status change re-fills the frames without a new
            # noise draw, so the emulator's noise sequence stays the one `rig simulate` draws.
            readings = self._readings = self.sensors.sample(state, self.plant.supply_pa)
            self._readings_t = self.plant.t_s
        if self.encoder is not None:
            self.encoder.fill(int(_clip(readings.encoder_counts, self._range("Encoder_Position", "Position"))))
        if self.pressures is not None:
            extra_a, extra_b, extra_s = self.faults.extra_pressure_noise()
            low_high = self._range("Pressures", "PressureA")
            self.pressures.fill(_clip(readings.pressure_a_pa + extra_a, low_high),
                                _clip(readings.pressure_b_pa + extra_b, low_high),
                                _clip(readings.pressure_supply_pa + extra_s, low_high))
        spool_range = self._range("ValveA_Status", "SpoolActual")
        for valve in self.valves:
            valve.fill(_clip(state.spool_m[valve.index], spool_range))
        self._frames_ready = True

    def _range(self, message: str, signal: str) -> tuple[float, float]:
        cache = self.__dict__.setdefault("_ranges", {})
        key = (message, signal)
        if key not in cache:
            codec = self.protocol.codec(message)
            layout = codec.signals[codec.index(signal)]
            if layout.minimum is None or layout.maximum is None:
                raise ValueError(f"DBC: {message}.{signal} needs a range (the emulator clips to it)")
            cache[key] = (float(layout.minimum), float(layout.maximum))
        return cache[key]

    # -- the other frames -------------------------------------------------------------------------
    def _on_setpoint(self, valve: ValveDevice, msg: can.Message) -> None:
        now = self._now_s
        if not self.params.lockstep:
            self.advance_to(now)   # the old setpoint held until this one arrived
        applied = valve.on_rpdo(msg.data, self.timers.watchdog_s(now))
        self._frames_ready = False
        if not applied:
            self.stats.setpoints_ignored += not valve.nmt.operational
            return
        self.stats.setpoints += 1
        if valve.enabled:
            self.time.start(now)   # the supply opens with the amplifier: the plant rests until then
        self._setpoints_pending += 1
        # Only once the model runs: a fault reset before arming is a set-point frame too, and must not
        # take the lockstep model's first (priming) step before the enabling one has arrived.
        if self._setpoints_pending >= len(self.valves) and not self._advanced_for_next and self.time.running:
            self._prepare_next_answer()

    def _on_nmt(self, msg: can.Message) -> None:
        if len(msg.data) != 2:
            self.health.wrong_dlc += 1
            return
        command, node = msg.data[0], msg.data[1]
        for device in self._device_tuple:   # on the bus (a bus-off device hears no NMT)
            if device.nmt.addressed(node):
                device.nmt_command(command, self.timers.producer_s(self._now_s))
        self._frames_ready = False

    def _on_estop(self, msg: can.Message) -> None:
        for valve in self.valves:
            valve.go_safe("estop")
        self._frames_ready = False

    def _on_rig_heartbeat(self, msg: can.Message) -> None:
        for valve in self.valves:
            if valve is not self._off_bus:
                valve.consumer.heard(msg.data, self.timers.watchdog_s(self._now_s))

    # -- time-driven ----------------------------------------------------------------------------------
    def _timed_faults(self) -> None:
        if not self.faults.timed_pending:
            return
        t = self.plant.t_s   # model time (= wall time since start in real time)
        if self.faults.encoder_sticks_now(t):
            self.sensors.freeze_encoder()
        if self.faults.valve_sticks_now(t):
            for valve in self.valves:
                self.plant.set_valve_stuck(valve.index)
        if self.faults.bus_off_now(t):
            self._go_bus_off()

    # -- bus faults ------------------------------------------------------------------------------------
    def _go_bus_off(self) -> None:
        device = self.devices.get(self.params.faults.bus_off_device)
        if device is None:
            return   # not impersonated here (absent, or valve_b of a five-port layout)
        self._off_bus = device
        self._device_tuple = tuple(d for d in self.devices.values() if d is not device)
        back = self.params.faults.bus_off_for_s
        self._off_until_s = math.inf if back is None else self._now_s + back
        self._frames_ready = False

    def _back_on_bus(self, now: float) -> None:
        """CiA 301 after bus-off recovery: a reset of communication, the boot-up message, pre-operational."""
        device = self._off_bus
        self._off_bus, self._off_until_s = None, math.inf
        self._device_tuple = tuple(self.devices.values())
        if device is not None:
            device.nmt_command(NmtCommand.RESET_COMMUNICATION, self.timers.producer_s(now))
        self._frames_ready = False

    def _send_babble(self) -> None:
        msg = self._babble
        if msg is None or not self.time.running:
            return
        for _ in range(self.faults.babble_due(self.plant.t_s)):
            if self.port.send(msg):
                self.stats.babbled += 1

    def _watch_valves(self, now: float) -> None:
        watch = self.timers.watchdog_s(now)   # lockstep: SYNCs are the clock
        for valve in self.valves:
            enabled = valve.enabled
            if valve.check_consumer(watch):   # EMCY either way, as a device does; a trip only if it mattered
                if enabled:
                    self.stats.heartbeat_trips += 1
                else:
                    self.stats.heartbeat_ended_safe += 1
                self._frames_ready = False
            if valve.check_deadline(watch):
                self.stats.deadline_trips += 1
                self._frames_ready = False

    def _guard_silent_rig(self, now: float) -> None:
        """Lockstep: a rig silent for lockstep_silence_s of wall time loses its enabled valves."""
        if self.timers.silent_s(now) <= self.params.lockstep_silence_s:
            return
        for valve in self.valves:
            if valve.enabled:
                valve.lose_rig()
                self.stats.silence_trips += 1
                self._frames_ready = False

    def _send_heartbeats(self, now: float) -> None:
        # Silence counts from the model's start (the rig arming), as the stuck faults do: counted from
        # power-on it would only ever fail the rig's bring-up, never a running loop's watchdog.
        silent = self.model_running and self.faults.heartbeats_silent(self.plant.t_s)
        beat = self.timers.producer_s(now)
        for device in self.devices.values():
            if device.heartbeat.due(beat) and not silent:
                self._send(device.heartbeat_frame())

    def _release_delayed(self, now: float) -> None:
        delayed = self._delayed
        while delayed and delayed[0][0] <= now:
            self._send(heapq.heappop(delayed)[2])

    def _emcy_all(self, code: int) -> None:
        for device in self.devices.values():
            if not device.nmt.stopped:
                device.emcy.signal(code)

    # -- sending -------------------------------------------------------------------------------------
    def _emit(self, msg: can.Message) -> None:
        """A sensor frame, through the drop and latency faults."""
        t = self.plant.t_s   # model time: the faults count from the rig's arming, as the timed ones do
        if self.faults.drop(t):
            self.stats.frames_dropped += 1
            return
        latency = self.faults.latency_s(t)
        if latency > 0.0:
            self._delayed_seq += 1
            copy = can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data), is_extended_id=False)
            heapq.heappush(self._delayed, (self._now_s + latency, self._delayed_seq, copy))
            return
        self._send(msg)

    def _send(self, msg: can.Message) -> None:
        if self._off_bus is not None and _addressed_to(msg, self._off_bus):
            self.stats.bus_off_lost += 1
            return
        if self.port.send(msg):
            self.stats.frames_sent += 1

    # -- reporting ----------------------------------------------------------------------------------------
    def summary(self) -> str:
        s = self.stats
        return (f"{s.syncs_served} SYNCs served ({s.syncs_prepared} prepared at the setpoint, "
                f"{s.syncs_stale} too stale to answer), {s.frames_sent} frames sent, {s.frames_dropped} dropped, "
                f"{s.foreign} foreign, {self.health.frames_bad - self.health.unknown_id} bad frames, "
                f"{s.heartbeat_trips} heartbeat trips, {s.deadline_trips} deadline trips, "
                + (f"the rig's heartbeat ended {s.heartbeat_ended_safe} time(s) with the valve already safe, "
                   if s.heartbeat_ended_safe else "")
                + (f"{s.silence_trips} valve(s) safe after {self.params.lockstep_silence_s:g} s of wall time "
                   "without a frame from the rig, " if s.silence_trips else "")
                + (f"{s.bus_off_lost} frames lost to bus-off, " if s.bus_off_lost else "")
                + (f"{s.babbled} babbled, " if s.babbled else "")
                + f"model t={self.plant.t_s:.3f} s")


def _addressed_to(msg: can.Message, device: EmulatedDevice) -> bool:
    """A node-addressed frame (CANopen function code + node id: PDO, SDO, EMCY, heartbeat) of this device."""
    frame_id = msg.arbitration_id
    return frame_id >= 0x080 and (frame_id & 0x7F) == device.node_id


def _queued_s(msg: can.Message) -> float:
    """How long a received frame waited for us (its receive timestamp is wall-clock time; 0: none)."""
    return time.time() - msg.timestamp if msg.timestamp > 0.0 else 0.0


def _clip(value: float, low_high: tuple[float, float]) -> float:
    low, high = low_high
    return low if value < low else high if value > high else value
