"""The plant emulator's CAN node: one process impersonating the rig's devices.

It drives a `Plant` and a `SensorModel` (the physics lives there, not here) and
speaks the rig's protocol through the drivers' device side (drivers.device_side):

- Devices: the encoder, the pressure transmitters and one valve amplifier per
  valve of the layout (valve_a; valve_b too for two_three_port). Each has its
  own NMT state and heartbeat.
- Boot: every device sends its boot-up (heartbeat with state 0) and enters
  PRE-OPERATIONAL, as CANopen devices do; it answers SYNC and takes setpoints
  only after an NMT start (NodeParams.start_operational=True makes the devices
  self-starting instead). NMT stop / enter pre-operational silence the PDOs,
  reset node / reset communication repeat the boot-up.
- SYNC c: the answering devices send their TPDOs echoing c (encoder and
  pressures on every SYNC, the valve status on the SYNCs the DBC's
  TransmissionType names).
- Setpoint RPDO: applied when it arrives and held until the next. A disabled
  valve, a valve that is not operational and a valve in its safe state hold
  spool 0 (centred/closed). Setpoints beyond the valve's max_spool_m are
  clamped, with the status word's clamped bit set.
- Heartbeat consumer: once a valve has heard the rig's heartbeat, a gap longer
  than rig_heartbeat_timeout_s sends it to its safe position by itself, with an
  EMCY 0x8130 (CiA 301 heartbeat error) and the fault and safe-position bits
  in its status word. It stays safe until a control word with fault reset
  (which also sends the EMCY error reset, code 0). An e-stop frame does the
  same without an EMCY.
- Time: the model clock starts when a valve amplifier is first enabled (at
  power-on for self-starting devices): until the rig arms, the plant rests in
  its initial state (as with the supply shut off), so a run starts from the
  state a simulation starts from.
  In real-time mode the model then follows time.perf_counter: it is advanced
  to the wall time at every received frame and at least every idle_step_s
  (with no SYNC at all it runs on with the last setpoints). In lockstep mode
  it advances exactly period_s per SYNC (advance, sample, send) and not
  otherwise, so a run is as fast as both sides compute; the first SYNC samples
  the model at t = 0 without advancing, so SYNC k sees t = (k - 1) period_s,
  exactly as `rig simulate` samples. Heartbeats, the rig's
  heartbeat timeout and the latency fault are wall-time in both modes.

Unknown and malformed frames are counted in the port's BusHealth (through the
drivers' FrameRouter), never raised.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from controllers.types import ValveLayout
from drivers.bus import BusPort
from drivers.codec import Values
from drivers.device_side import DeviceSide
from drivers.protocol import ControlWord, NmtCommand, NmtState, NodeIds, Protocol, StatusWord
from drivers.router import FrameRouter
from plant_emulator.faults import FaultInjector, FaultParams
from plant_emulator.plant import Plant
from plant_emulator.sensors import SensorModel

Clock = Callable[[], float]

EMCY_HEARTBEAT_ERROR = 0x8130        # CiA 301: life guard error or heartbeat error
EMCY_ERROR_RESET = 0x0000            # CiA 301: error reset / no error
ERROR_REGISTER_COMMUNICATION = 0x11  # CiA 301 error register: generic error (bit 0) + communication (bit 4)
_MIN_ADVANCE_S = 1.0e-6              # shorter real-time gaps wait for the next event
STALE_SYNC_PERIODS = 2.0             # real time: a SYNC queued longer than this is not answered

VALVE_ROLES = ("valve_a", "valve_b")
_STATUS_MESSAGES = ("ValveA_Status", "ValveB_Status")


@dataclass(frozen=True, slots=True)
class NodeParams:
    """How the node behaves on the bus (the plant and sensors come as objects)."""

    layout: ValveLayout = ValveLayout.FIVE_PORT
    node_ids: NodeIds = field(default_factory=NodeIds)
    period_s: float = 1.0e-3              # lockstep: model time per SYNC
    lockstep: bool = False
    heartbeat_period_s: float = 0.1
    rig_heartbeat_timeout_s: float = 0.3  # the valves' consumer heartbeat time for the rig
    idle_step_s: float = 1.0e-3           # real time: longest gap between model advances
    start_operational: bool = False       # False: CANopen boot (pre-operational until NMT start)
    faults: FaultParams = field(default_factory=FaultParams)

    def __post_init__(self) -> None:
        for name in ("period_s", "heartbeat_period_s", "rig_heartbeat_timeout_s", "idle_step_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"NodeParams.{name} must be finite and > 0, got {value!r}")


@dataclass(slots=True)
class NodeStats:
    syncs_served: int = 0
    syncs_ignored: int = 0      # no device operational
    syncs_stale: int = 0        # real time: queued too long to be worth an answer
    frames_sent: int = 0
    frames_dropped: int = 0     # drop fault
    setpoints: int = 0
    setpoints_ignored: int = 0  # valve not operational
    heartbeat_trips: int = 0    # valve safe by the rig-heartbeat watchdog (per valve)
    emcy_sent: int = 0


@dataclass(slots=True)
class ValveDevice:
    """One valve amplifier's state as the rig sees it through its status word."""

    index: int
    role: str
    enabled: bool = False
    setpoint_m: float = 0.0
    clamped: bool = False
    safe_reason: str | None = None   # "heartbeat" or "estop": latched until a fault reset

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
        if self.safe_reason == "heartbeat":
            word |= StatusWord.FAULT
        if self.clamped:
            word |= StatusWord.SETPOINT_CLAMPED
        return int(word)

    def go_safe(self, reason: str | None) -> None:
        self.enabled = False
        self.setpoint_m = 0.0
        if reason is not None:
            self.safe_reason = reason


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
        self.protocol = Protocol(params.node_ids)
        self.side = DeviceSide(self.protocol)
        self.health = port.health
        self.router = FrameRouter(self.protocol, port.health)
        self.stats = NodeStats()
        self.faults = FaultInjector(params.faults)
        count = params.layout.valve_count
        self.valves = [ValveDevice(i, VALVE_ROLES[i]) for i in range(count)]
        self.roles: tuple[str, ...] = ("encoder", "pressures", *VALVE_ROLES[:count])
        self.nmt_state: dict[str, NmtState] = dict.fromkeys(self.roles, NmtState.PRE_OPERATIONAL)
        self._node_id = {role: getattr(params.node_ids, role) for role in self.roles}
        self._max_spool_m = plant.params.cylinder.max_spool_m
        self._pressure_range = _signal_range(self.protocol, "Pressures", "PressureA")
        self._counts_range = _signal_range(self.protocol, "Encoder_Position", "Position")
        self._spool_range = _signal_range(self.protocol, "ValveA_Status", "SpoolActual")
        self._subscribe()
        self._started_s: float | None = None
        self._model_origin_s: float | None = None   # wall time of model time 0 (None: not running yet)
        self._lockstep_primed = False                # lockstep: the t = 0 sample has been taken
        self._now_s = 0.0
        self._next_heartbeat_s = math.inf
        self._rig_seen_s: float | None = None
        self._delayed: list[tuple[float, int, can.Message]] = []
        self._delayed_seq = 0

    # -- wiring ---------------------------------------------------------------
    def _subscribe(self) -> None:
        ids = self.protocol.ids
        self.router.subscribe(ids.sync, self._on_sync)
        self.router.subscribe(ids.nmt, self._on_nmt)
        self.router.subscribe(ids.estop, self._on_estop)
        self.router.subscribe(ids.heartbeat["rig"], self._on_rig_heartbeat)
        for valve in self.valves:
            self.router.subscribe(ids.valve_setpoint[valve.index], self._setpoint_handler(valve))

    def _setpoint_handler(self, valve: ValveDevice) -> Callable[[Values, can.Message], None]:
        return lambda values, msg: self._on_setpoint(valve, values)

    # -- lifecycle --------------------------------------------------------------
    @property
    def started(self) -> bool:
        return self._started_s is not None

    def start(self, now_s: float | None = None) -> None:
        """Power on: the model clock starts, every device boots (boot-up message)."""
        now = self.clock() if now_s is None else now_s
        self._started_s = now
        self._now_s = now
        if self.params.start_operational:
            self._start_model(now)
        for role in self.roles:
            self._boot(role)
        self._next_heartbeat_s = now + self.params.heartbeat_period_s

    @property
    def model_running(self) -> bool:
        return self._model_origin_s is not None

    def _start_model(self, now: float) -> None:
        if self._model_origin_s is None:
            self._model_origin_s = now - self.plant.t_s   # model time t_s corresponds to wall time now

    def elapsed_s(self, now_s: float | None = None) -> float:
        """Wall time since start()."""
        now = self.clock() if now_s is None else now_s
        return 0.0 if self._started_s is None else now - self._started_s

    def _boot(self, role: str) -> None:
        self._send(self.side.boot_up(role))
        self.nmt_state[role] = NmtState.OPERATIONAL if self.params.start_operational else NmtState.PRE_OPERATIONAL
        if role in VALVE_ROLES:
            self._leave_operational(role)

    # -- events ---------------------------------------------------------------------
    def handle(self, msg: can.Message, now_s: float | None = None) -> bool:
        """One received frame (advancing the real-time model to now first); True if it was good."""
        now = self.clock() if now_s is None else now_s
        if not self.params.lockstep:
            self.advance_to(now)
        self._now_s = now
        return self.router.dispatch(msg)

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
        self._timed_faults()
        self._watch_rig_heartbeat(now)
        self._send_heartbeats(now)
        self._release_delayed(now)
        wake = now + self.params.idle_step_s
        if self._delayed:
            wake = min(wake, self._delayed[0][0])
        return min(wake, self._next_heartbeat_s)

    def advance_to(self, now_s: float) -> None:
        """Real time: integrate the model up to wall time now_s with the valves' current commands."""
        if self._model_origin_s is None:
            return
        dt = (now_s - self._model_origin_s) - self.plant.t_s
        if dt >= _MIN_ADVANCE_S:
            self.plant.advance(dt, self.commands())

    def commands(self) -> tuple[float, ...]:
        return tuple(valve.command_m for valve in self.valves)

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
            if now >= wake:        # time-driven work only when due: handle() advances the model itself
                wake = self.service(now)
            errors = self.health.receive_errors
            msg = port.recv(max(0.0, min(wake, end) - clock()))
            if msg is not None:
                self.handle(msg)
                if delayed and delayed[0][0] < wake:   # a SYNC under the latency fault queued frames
                    wake = delayed[0][0]
            elif self.health.receive_errors != errors:
                time.sleep(self.params.idle_step_s)  # a failing bus returns at once: do not spin on it

    # -- frame handlers ------------------------------------------------------------------
    def _on_sync(self, values: Values, msg: can.Message) -> None:
        counter = int(values[0])
        if not self.params.lockstep and _queued_s(msg) > STALE_SYNC_PERIODS * self.params.period_s:
            # Held up (a stalled CPU) while SYNCs queued: answering each in turn would keep every
            # answer behind, and the rig takes an answer at most one cycle late. Answer the newest.
            self.stats.syncs_stale += 1
            return
        if self.params.lockstep and self._model_origin_s is not None:
            if self._lockstep_primed:
                self.plant.advance(self.params.period_s, self.commands())
                self._timed_faults()
            self._lockstep_primed = True
        operational = self.nmt_state
        encoder_on = operational["encoder"] is NmtState.OPERATIONAL
        pressures_on = operational["pressures"] is NmtState.OPERATIONAL
        valves_on = [v for v in self.valves if operational[v.role] is NmtState.OPERATIONAL]
        if not (encoder_on or pressures_on or valves_on):
            self.stats.syncs_ignored += 1
            return
        self.stats.syncs_served += 1
        state = self.plant.state
        readings = self.sensors.sample(state, self.plant.supply_pa)
        side = self.side
        if encoder_on:
            counts = int(_clip(readings.encoder_counts, self._counts_range))
            self._emit(side.encoder_position(counts, counter))
        if pressures_on:
            extra_a, extra_b, extra_s = self.faults.extra_pressure_noise()
            low_high = self._pressure_range
            self._emit(side.pressures(
                _clip(readings.pressure_a_pa + extra_a, low_high),
                _clip(readings.pressure_b_pa + extra_b, low_high),
                _clip(readings.pressure_supply_pa + extra_s, low_high),
                counter,
            ))
        for valve in valves_on:
            if side.due_on_sync(_STATUS_MESSAGES[valve.index], counter):
                spool = _clip(state.spool_m[valve.index], self._spool_range)
                self._emit(side.valve_status(valve.index, valve.status_word(), spool, counter))

    def _on_setpoint(self, valve: ValveDevice, values: Values) -> None:
        if self.nmt_state[valve.role] is not NmtState.OPERATIONAL:
            self.stats.setpoints_ignored += 1
            return
        self.stats.setpoints += 1
        word = int(values[0])
        if word & ControlWord.FAULT_RESET and valve.safe_reason is not None:
            if valve.safe_reason == "heartbeat":
                self._send_emcy(valve.role, EMCY_ERROR_RESET, 0)
            valve.safe_reason = None
        setpoint = float(values[1])
        limit = self._max_spool_m
        valve.clamped = abs(setpoint) > limit
        if valve.clamped:
            setpoint = math.copysign(limit, setpoint)
        valve.enabled = bool(word & ControlWord.ENABLE)
        valve.setpoint_m = setpoint if valve.enabled else 0.0
        if valve.enabled:
            self._start_model(self._now_s)   # the supply opens with the amplifier: the plant rests until then

    def _on_nmt(self, values: Values, msg: can.Message) -> None:
        command, node = int(values[0]), int(values[1])
        for role in self.roles:
            if node not in (0, self._node_id[role]):
                continue
            if command == NmtCommand.START:
                self.nmt_state[role] = NmtState.OPERATIONAL
            elif command == NmtCommand.STOP:
                self.nmt_state[role] = NmtState.STOPPED
            elif command == NmtCommand.ENTER_PRE_OPERATIONAL:
                self.nmt_state[role] = NmtState.PRE_OPERATIONAL
            elif command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
                if command == NmtCommand.RESET_NODE and role in VALVE_ROLES:
                    self._valve(role).safe_reason = None   # application reset: power-on state
                self._boot(role)
            if self.nmt_state[role] is not NmtState.OPERATIONAL and role in VALVE_ROLES:
                self._leave_operational(role)

    def _on_estop(self, values: Values, msg: can.Message) -> None:
        for valve in self.valves:
            valve.go_safe("estop")

    def _on_rig_heartbeat(self, values: Values, msg: can.Message) -> None:
        self._rig_seen_s = self._now_s

    # -- time-driven ------------------------------------------------------------------------
    def _timed_faults(self) -> None:
        if not self.faults.timed_pending:
            return
        t = self.plant.t_s   # model time (= wall time since start in real time)
        if self.faults.encoder_sticks_now(t):
            self.sensors.freeze_encoder()
        if self.faults.valve_sticks_now(t):
            for valve in self.valves:
                self.plant.set_valve_stuck(valve.index)

    def _watch_rig_heartbeat(self, now: float) -> None:
        """CiA 301 heartbeat consumer: armed by the first rig heartbeat, active unless stopped."""
        seen = self._rig_seen_s
        if seen is None or now - seen <= self.params.rig_heartbeat_timeout_s:
            return
        for valve in self.valves:
            if valve.safe_reason is None and self.nmt_state[valve.role] is not NmtState.STOPPED:
                valve.go_safe("heartbeat")
                self.stats.heartbeat_trips += 1
                self._send_emcy(valve.role, EMCY_HEARTBEAT_ERROR, ERROR_REGISTER_COMMUNICATION)

    def _send_heartbeats(self, now: float) -> None:
        if now < self._next_heartbeat_s:
            return
        if not self.faults.heartbeats_silent(self.elapsed_s(now)):
            for role in self.roles:
                self._send(self.side.heartbeat(role, self.nmt_state[role]))
        # Absolute schedule; after a stall restart from now instead of bursting.
        self._next_heartbeat_s = max(self._next_heartbeat_s + self.params.heartbeat_period_s, now)

    def _release_delayed(self, now: float) -> None:
        delayed = self._delayed
        while delayed and delayed[0][0] <= now:
            self._send(heapq.heappop(delayed)[2])

    # -- sending ---------------------------------------------------------------------------
    def _emit(self, msg: can.Message) -> None:
        """A sensor frame, through the drop and latency faults."""
        if self.faults.drop():
            self.stats.frames_dropped += 1
            return
        latency = self.params.faults.latency_s
        if latency > 0.0:
            self._delayed_seq += 1
            heapq.heappush(self._delayed, (self._now_s + latency, self._delayed_seq, msg))
            return
        self._send(msg)

    def _send(self, msg: can.Message) -> None:
        if self.port.send(msg):
            self.stats.frames_sent += 1

    def _send_emcy(self, role: str, code: int, register: int) -> None:
        self._send(self.side.emcy(role, code, register))
        self.stats.emcy_sent += 1

    def _valve(self, role: str) -> ValveDevice:
        return self.valves[VALVE_ROLES.index(role)]

    def _leave_operational(self, role: str) -> None:
        """A valve that stops taking setpoints holds its safe position (the last setpoint is void)."""
        self._valve(role).go_safe(None)

    # -- reporting -------------------------------------------------------------------------------
    def summary(self) -> str:
        s = self.stats
        return (f"{s.syncs_served} SYNCs served ({s.syncs_stale} too stale to answer), {s.frames_sent} frames sent, "
                f"{s.frames_dropped} dropped, "
                f"{self.health.frames_bad} bad frames, {s.heartbeat_trips} heartbeat trips, "
                f"model t={self.plant.t_s:.3f} s")


def _queued_s(msg: can.Message) -> float:
    """How long a received frame waited for us (its receive timestamp is wall-clock time; 0: none)."""
    return time.time() - msg.timestamp if msg.timestamp > 0.0 else 0.0


def _signal_range(protocol: Protocol, message: str, signal: str) -> tuple[float, float]:
    codec = protocol.codec(message)
    layout = codec.signals[codec.index(signal)]
    return float(layout.minimum), float(layout.maximum)


def _clip(value: float, low_high: tuple[float, float]) -> float:
    low, high = low_high
    return low if value < low else high if value > high else value
