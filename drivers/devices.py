"""One class per device of the rig, seen from the rig's side.

Devices never touch a bus: they send through a FrameSink (any callable taking a
can.Message, e.g. a BusPort) and receive decoded values from a FrameRouter by
subscription. So a list's append method is a complete fake transport in tests.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Generic, TypeVar
from typing import Protocol as TypingProtocol

import can

from drivers.bus import FrameSink
from drivers.codec import Values
from drivers.protocol import (
    CanProtocol,
    ControlWord,
    NmtCommand,
    NmtState,
    StatusWord,
    next_sync_counter,
)
from drivers.router import Handler

Clock = Callable[[], float]


# -- measurements -----------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Measurement:
    """What a sensor frame said, when it arrived (msg.timestamp) and which SYNC it answers."""

    timestamp_s: float
    sync_counter: int


@dataclass(frozen=True, slots=True)
class EncoderMeasurement(Measurement):
    position_m: float
    counts: int


@dataclass(frozen=True, slots=True)
class PressureMeasurement(Measurement):
    pressure_a_pa: float
    pressure_b_pa: float
    supply_pa: float


@dataclass(frozen=True, slots=True)
class ValveStatusMeasurement(Measurement):
    status: int
    spool_actual_m: float

    @property
    def enabled(self) -> bool:
        return bool(self.status & StatusWord.ENABLED)

    @property
    def fault(self) -> bool:
        return bool(self.status & StatusWord.FAULT)

    @property
    def safe_position(self) -> bool:
        return bool(self.status & StatusWord.SAFE_POSITION)


# -- the seam: what the rig asks of each kind of device -------------------------------------
class PositionSensor(TypingProtocol):
    """Anything that gives the piston position per SYNC (the DBC encoder, a CiA 406 encoder, ...)."""

    counter_by_arrival: Callable[[float], int] | None   # None: its TPDO echoes the SYNC counter

    def subscriptions(self) -> Mapping[int, Handler]: ...

    def read(self) -> EncoderMeasurement | None: ...

    def fresh(self, sync_counter: int) -> bool: ...


class PressureSensor(TypingProtocol):
    """Chamber and supply pressures per SYNC."""

    counter_by_arrival: Callable[[float], int] | None   # None: its TPDO echoes the SYNC counter

    def subscriptions(self) -> Mapping[int, Handler]: ...

    def read(self) -> PressureMeasurement | None: ...

    def fresh(self, sync_counter: int) -> bool: ...


class Valve(TypingProtocol):
    """One valve amplifier: a setpoint frame per cycle out, its status in."""

    counter_by_arrival: Callable[[float], int] | None   # None: its TPDO echoes the SYNC counter

    valve_index: int
    status_message: str          # the DBC message of its status (its SYNC divider)

    def subscriptions(self) -> Mapping[int, Handler]: ...

    def setpoint_frame(self, spool_m: float, *, enable: bool = True, fault_reset: bool = False) -> can.Message: ...

    def read(self) -> ValveStatusMeasurement | None: ...

    def fresh(self, sync_counter: int) -> bool: ...


M = TypeVar("M", bound=Measurement)


class _SyncAnswers(Generic[M]):
    """The latest measurement a device's TPDO carried (its answer to SYNC); `fresh(c)`: it answers SYNC c.

    Sensors and the valve amplifiers (their status and actual spool) share it.
    """

    latest: M | None
    # A catalogue device whose TPDO ends before the SYNC-counter byte (our object 0x2000 is not
    # mapped): the SYNC a frame answers is judged by when it arrived (SyncProducer.counter_at).
    counter_by_arrival: Callable[[float], int] | None = None

    def read(self) -> M | None:
        return self.latest

    def _answered(self, echoed: float, msg: can.Message) -> int:
        """The SYNC this frame answers: the counter it echoes, or the one its arrival time tells."""
        by_arrival = self.counter_by_arrival
        return int(echoed) if by_arrival is None else by_arrival(msg.timestamp)

    def fresh(self, sync_counter: int) -> bool:
        latest = self.latest
        return latest is not None and latest.sync_counter == sync_counter


class Encoder(_SyncAnswers[EncoderMeasurement]):
    """Position = direction * counts * resolution - zero_offset (the reading at x1 = 0)."""

    def __init__(
        self, protocol: CanProtocol, resolution_m: float | None = None,
        zero_offset_m: float = 0.0, direction: int = 1,
    ) -> None:
        if direction not in (1, -1):
            raise ValueError(f"encoder direction must be 1 or -1, not {direction!r}")
        resolution = protocol.encoder_resolution_m if resolution_m is None else resolution_m
        if not resolution > 0.0:
            raise ValueError(f"encoder resolution must be positive metres per count, not {resolution!r}")
        self.frame_id = protocol.ids.encoder
        self.resolution_m = resolution
        self.zero_offset_m = zero_offset_m
        self.direction = direction
        codec = protocol.codec("Encoder_Position")
        self._i_counts, self._i_counter = codec.index("Position"), codec.index("SyncCounter")
        self.latest = None

    def subscriptions(self) -> Mapping[int, Handler]:
        return {self.frame_id: self._on_position}

    def counts_to_m(self, counts: int) -> float:
        return self.direction * counts * self.resolution_m - self.zero_offset_m

    def _on_position(self, values: Values, msg: can.Message) -> None:
        counts = int(values[self._i_counts])
        self.latest = EncoderMeasurement(msg.timestamp, self._answered(values[self._i_counter], msg),
                                         self.counts_to_m(counts), counts)


class PressureSensors(_SyncAnswers[PressureMeasurement]):
    def __init__(self, protocol: CanProtocol) -> None:
        self.frame_id = protocol.ids.pressures
        codec = protocol.codec("Pressures")
        self._indices = tuple(codec.index(n) for n in ("PressureA", "PressureB", "PressureSupply", "SyncCounter"))
        self.latest = None

    def subscriptions(self) -> Mapping[int, Handler]:
        return {self.frame_id: self._on_pressures}

    def _on_pressures(self, values: Values, msg: can.Message) -> None:
        a, b, s, c = self._indices
        self.latest = PressureMeasurement(msg.timestamp, self._answered(values[c], msg),
                                          float(values[a]), float(values[b]), float(values[s]))


class ValveAmplifier(_SyncAnswers[ValveStatusMeasurement]):
    """One valve amplifier: setpoints out (RPDO), status and actual spool in (TPDO).

    setpoint_frame never raises: a setpoint outside the DBC's range is clamped to
    it (counted in `clamped`), a non-finite one disables the valve (safe position).
    send_setpoint hands that frame to the sink given at construction (None: build frames only).
    """

    def __init__(self, protocol: CanProtocol, sink: FrameSink | None = None, valve_index: int = 0) -> None:
        if valve_index not in (0, 1):
            raise ValueError(f"valve index must be 0 (valve A) or 1 (valve B), not {valve_index!r}")
        self.valve_index = valve_index
        prefix = "ValveA" if valve_index == 0 else "ValveB"
        self._sink = sink
        self._setpoint_id = protocol.ids.valve_setpoint[valve_index]
        self._status_id = protocol.ids.valve_status[valve_index]
        self.status_message = f"{prefix}_Status"
        setpoint_codec = protocol.require_signals(f"{prefix}_Setpoint", ("ControlWord", "Setpoint"))
        self._encode = setpoint_codec.encode_values
        spool = setpoint_codec.signals[1]
        if spool.minimum is None or spool.maximum is None:
            raise ValueError(f"DBC: {prefix}_Setpoint.Setpoint needs a range (the setpoint is clamped to it)")
        self.setpoint_min_m = float(spool.minimum)
        self.setpoint_max_m = float(spool.maximum)
        status_codec = protocol.codec(self.status_message)
        self._i_status = status_codec.index("StatusWord")
        self._i_spool = status_codec.index("SpoolActual")
        self._i_counter = status_codec.index("SyncCounter")
        self.latest = None
        self.enabled = False
        self.clamped = 0
        self.last_sent_m = 0.0

    def subscriptions(self) -> Mapping[int, Handler]:
        return {self._status_id: self._on_status}

    def setpoint_frame(self, spool_m: float, *, enable: bool = True, fault_reset: bool = False) -> can.Message:
        """This cycle's setpoint RPDO (control word + set-point); remembers what it carries."""
        if not math.isfinite(spool_m):
            enable, spool_m = False, 0.0
        if spool_m < self.setpoint_min_m or spool_m > self.setpoint_max_m:
            self.clamped += 1
            spool_m = min(max(spool_m, self.setpoint_min_m), self.setpoint_max_m)
        word = (ControlWord.ENABLE if enable else 0) | (ControlWord.FAULT_RESET if fault_reset else 0)
        self.enabled = enable
        self.last_sent_m = spool_m
        return can.Message(arbitration_id=self._setpoint_id, data=self._encode(int(word), spool_m), is_extended_id=False)

    def send_setpoint(self, spool_m: float, *, enable: bool = True, fault_reset: bool = False) -> float:
        """Send the setpoint for this cycle; returns the spool position actually sent [m]."""
        frame = self.setpoint_frame(spool_m, enable=enable, fault_reset=fault_reset)
        if self._sink is not None:
            self._sink(frame)
        return self.last_sent_m

    def disable(self) -> None:
        """Safe position: enable cleared, setpoint 0."""
        self.send_setpoint(0.0, enable=False)

    def fault_reset(self) -> None:
        self.send_setpoint(0.0, enable=False, fault_reset=True)

    def _on_status(self, values: Values, msg: can.Message) -> None:
        self.latest = ValveStatusMeasurement(
            msg.timestamp, self._answered(values[self._i_counter], msg), int(values[self._i_status]),
            float(values[self._i_spool]),
        )


# -- SYNC, NMT, heartbeat --------------------------------------------------------------
ANSWER_WINDOW_S = 1.0   # counter_at: a frame this long after the last SYNC answers none


class SyncProducer:
    """SYNC with the CiA 301 counter (1..240). The loop calls send() at the start of each cycle."""

    def __init__(self, protocol: CanProtocol, sink: FrameSink, clock: Callable[[], float] = time.time) -> None:
        """clock: the base of python-can's msg.timestamp (counter_at compares the two)."""
        self._sink = sink
        self._clock = clock
        self._id = protocol.ids.sync
        protocol.require_signals("SYNC", ("Counter",))
        self.counter = 0  # last counter sent; 0 before the first SYNC
        # (time.time() just before sending, counter) of the SYNC before the last, and of the last
        self._sent: tuple[tuple[float, int], tuple[float, int]] = ((-math.inf, 0), (-math.inf, 0))

    def send(self) -> int:
        """Send the next SYNC; returns its counter (what this cycle's answers will echo)."""
        self.counter = next_sync_counter(self.counter)
        self._sent = (self._sent[1], (self._clock(), self.counter))
        self._sink(can.Message(arbitration_id=self._id, data=bytes((self.counter,)), is_extended_id=False))
        return self.counter

    def counter_at(self, timestamp_s: float) -> int:
        """The SYNC a frame received at timestamp_s (python-can's msg.timestamp: time.time() base,
        the kernel's receive time on SocketCAN) answers: the last one sent before it; 0 (none) when
        it arrived before the SYNC before the last, or carries no receive time."""
        (before_last_s, before_last), (last_s, last) = self._sent
        if timestamp_s >= last_s:
            # Seconds after it: no answer to it, or a bus whose timestamps are on another clock
            # (then nothing counts as fresh and the run trips on staleness, never on old data).
            return last if timestamp_s - last_s < ANSWER_WINDOW_S else 0
        if timestamp_s >= before_last_s:
            return before_last
        return 0

    def frames(self) -> list[can.Message]:
        """One full counter period of SYNC frames (1..240)."""
        return [
            can.Message(arbitration_id=self._id, data=bytes((c,)), is_extended_id=False)
            for c in range(1, 241)
        ]

    def start_periodic(self, bus: can.BusABC, period_s: float) -> can.broadcastmanager.CyclicSendTaskABC:
        """Hand the SYNC to bus.send_periodic: the kernel's broadcast manager on SocketCAN
        (it cycles the 240 counter frames itself), a Python thread on other interfaces."""
        return bus.send_periodic(self.frames(), period_s, store_task=False)


class NmtMaster:
    """NMT commands; node 0 addresses every node."""

    def __init__(self, protocol: CanProtocol, sink: FrameSink) -> None:
        self._sink = sink
        self._id = protocol.ids.nmt
        self._node_ids = protocol.node_ids

    def command(self, command: NmtCommand, node: int | str = 0) -> None:
        node_id = getattr(self._node_ids, node) if isinstance(node, str) else node
        if not 0 <= node_id <= 127:
            raise ValueError(f"NMT node {node!r}: must be 0 (all) or a node id 1..127")
        self._sink(can.Message(arbitration_id=self._id, data=bytes((int(command), node_id)), is_extended_id=False))

    def start(self, node: int | str = 0) -> None:
        self.command(NmtCommand.START, node)

    def stop(self, node: int | str = 0) -> None:
        self.command(NmtCommand.STOP, node)

    def enter_pre_operational(self, node: int | str = 0) -> None:
        self.command(NmtCommand.ENTER_PRE_OPERATIONAL, node)

    def reset_node(self, node: int | str = 0) -> None:
        self.command(NmtCommand.RESET_NODE, node)

    def reset_communication(self, node: int | str = 0) -> None:
        self.command(NmtCommand.RESET_COMMUNICATION, node)


class HeartbeatProducer:
    """This node's heartbeat; tick() from the loop sends it when its period (DBC) is due."""

    def __init__(
        self, protocol: CanProtocol, sink: FrameSink, role: str = "rig",
        period_s: float | None = None, clock: Clock = time.monotonic,
    ) -> None:
        self._sink = sink
        self._id = protocol.ids.heartbeat[role]
        self.period_s = protocol.heartbeat_period_s(role) if period_s is None else period_s
        self._clock = clock
        self.state = NmtState.PRE_OPERATIONAL
        self._next_s = -math.inf

    def boot_up(self) -> None:
        self._sink(can.Message(arbitration_id=self._id, data=bytes((NmtState.BOOT_UP,)), is_extended_id=False))
        self._next_s = self._clock()  # first regular heartbeat right after the boot-up

    def tick(self, now_s: float | None = None) -> bool:
        now = self._clock() if now_s is None else now_s
        if now < self._next_s:
            return False
        self._sink(can.Message(arbitration_id=self._id, data=bytes((int(self.state),)), is_extended_id=False))
        # Absolute schedule; after a long stall restart from now instead of bursting.
        self._next_s = max(self._next_s + self.period_s, now) if math.isfinite(self._next_s) else now + self.period_s
        return True


@dataclass(frozen=True, slots=True)
class NodeStatus:
    role: str
    node_id: int
    state: int | None          # NMT state of the last heartbeat, None: none yet
    last_seen_s: float | None  # monitor clock
    boot_count: int


@dataclass(frozen=True, slots=True)
class HeartbeatFault:
    """kind: 'missing' (never heard), 'late' (heartbeat older than the timeout),
    'rebooted' (a boot-up heard after the node had been seen), 'not_operational'."""

    role: str
    node_id: int
    kind: str
    age_s: float


class HeartbeatMonitor:
    """Heartbeat consumer: one timeout per node (CiA 301 consumer heartbeat time).

    Receive times are taken from `clock` (not msg.timestamp, whose clock differs
    between transports).
    """

    def __init__(
        self, protocol: CanProtocol, timeouts_s: Mapping[str, float], clock: Clock = time.monotonic,
        require_operational: bool = False,
    ) -> None:
        self._clock = clock
        self.require_operational = require_operational
        self._role_of_id = {protocol.ids.heartbeat[role]: role for role in timeouts_s}
        self._node_ids = {role: getattr(protocol.node_ids, role) for role in timeouts_s}
        for role, timeout in timeouts_s.items():
            if not timeout > 0:
                raise ValueError(f"heartbeat timeout of {role} must be positive, not {timeout!r}")
        self.timeouts_s = dict(timeouts_s)
        self._state: dict[str, int | None] = dict.fromkeys(timeouts_s)
        self._last_seen: dict[str, float | None] = dict.fromkeys(timeouts_s)
        self._boots: dict[str, int] = dict.fromkeys(timeouts_s, 0)
        self._rebooted: set[str] = set()
        self.start()

    def start(self) -> None:
        """(Re)start the watch: a node unheard for its timeout from now is missing."""
        self._started_s = self._clock()
        self._quiet_until_s = -math.inf

    def subscriptions(self) -> Mapping[int, Handler]:
        return dict.fromkeys(self._role_of_id, self._on_heartbeat)

    def _on_heartbeat(self, values: Values, msg: can.Message) -> None:
        role = self._role_of_id[msg.arbitration_id]
        state = int(values[0])
        if state == NmtState.BOOT_UP:
            if self._last_seen[role] is not None:
                self._rebooted.add(role)
                self._quiet_until_s = -math.inf
            self._boots[role] += 1
        elif self.require_operational and state != NmtState.OPERATIONAL:
            self._quiet_until_s = -math.inf
        self._state[role] = state
        self._last_seen[role] = self._clock()

    def status(self, role: str) -> NodeStatus:
        return NodeStatus(role, self._node_ids[role], self._state[role], self._last_seen[role], self._boots[role])

    def check(self, now_s: float | None = None) -> list[HeartbeatFault]:
        """Faults now; empty when every watched node is alive (a reboot is reported once)."""
        now = self._clock() if now_s is None else now_s
        if now < self._quiet_until_s:
            return []   # the loop asks every cycle; nothing can have expired yet
        faults = []
        for role, timeout in self.timeouts_s.items():
            node, seen = self._node_ids[role], self._last_seen[role]
            if seen is None:
                if now - self._started_s > timeout:
                    faults.append(HeartbeatFault(role, node, "missing", now - self._started_s))
                continue
            if now - seen > timeout:
                faults.append(HeartbeatFault(role, node, "late", now - seen))
            if role in self._rebooted:
                faults.append(HeartbeatFault(role, node, "rebooted", now - seen))
            if self.require_operational and self._state[role] not in (NmtState.OPERATIONAL, NmtState.BOOT_UP):
                faults.append(HeartbeatFault(role, node, "not_operational", now - seen))
        self._rebooted.clear()
        if not faults:
            # Silent until the first heartbeat could expire (a newer one only moves that later).
            self._quiet_until_s = min(
                (seen if seen is not None else self._started_s) + self.timeouts_s[role]
                for role, seen in self._last_seen.items()
            )
        return faults


# -- EMCY and e-stop ---------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class EmcyEvent:
    role: str
    node_id: int
    error_code: int
    error_register: int
    manufacturer_data: int
    timestamp_s: float

    @property
    def is_reset(self) -> bool:
        """CiA 301: error code 0 means the device's errors are cleared."""
        return self.error_code == 0


class EmcyMonitor:
    """Collects EMCY frames; `active` holds each node's latest error (cleared by an error reset)."""

    def __init__(self, protocol: CanProtocol, roles: Iterable[str], history: int = 64) -> None:
        self._role_of_id = {protocol.ids.emcy[role]: role for role in roles}
        self._node_ids = {role: getattr(protocol.node_ids, role) for role in roles}
        codec = protocol.codec("EMCY_Encoder")
        self._i = tuple(codec.index(n) for n in ("ErrorCode", "ErrorRegister", "ManufacturerData"))
        self.events: deque[EmcyEvent] = deque(maxlen=history)
        self.active: dict[str, EmcyEvent] = {}
        self.count = 0

    def subscriptions(self) -> Mapping[int, Handler]:
        return dict.fromkeys(self._role_of_id, self._on_emcy)

    def _on_emcy(self, values: Values, msg: can.Message) -> None:
        role = self._role_of_id[msg.arbitration_id]
        code, register, manufacturer = (int(values[i]) for i in self._i)
        event = EmcyEvent(role, self._node_ids[role], code, register, manufacturer, msg.timestamp)
        self.events.append(event)
        self.count += 1
        if event.is_reset:
            self.active.pop(role, None)
        else:
            self.active[role] = event

    def pop_events(self) -> list[EmcyEvent]:
        events = list(self.events)
        self.events.clear()
        return events


@dataclass(frozen=True, slots=True)
class EStopEvent:
    source_node: int
    reason: int
    timestamp_s: float


class EStopListener:
    """Latches the first e-stop frame heard until reset()."""

    def __init__(self, protocol: CanProtocol) -> None:
        self._id = protocol.ids.estop
        protocol.require_signals("EStop", ("SourceNode", "Reason"))
        self.event: EStopEvent | None = None
        self.count = 0

    @property
    def triggered(self) -> bool:
        return self.event is not None

    def subscriptions(self) -> Mapping[int, Handler]:
        return {self._id: self._on_estop}

    def _on_estop(self, values: Values, msg: can.Message) -> None:
        self.count += 1
        if self.event is None:
            self.event = EStopEvent(int(values[0]), int(values[1]), msg.timestamp)

    def reset(self) -> None:
        self.event = None


def send_estop(protocol: CanProtocol, sink: FrameSink, source_node: int, reason: int) -> None:
    """Broadcast an e-stop (any node may)."""
    sink(protocol.message("EStop", source_node, int(reason)))
