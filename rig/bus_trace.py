"""`rig bus dump CONFIG OUT` and `rig bus replay TRACE CONFIG`: live capture and replay on the configured bus.

dump listens to everything the bus carries and sends nothing itself; each frame goes to the trace
file as it arrives (python-can's writer for the suffix), and at the end (--duration, Ctrl-C or
SIGTERM) a table: frames per id, rate, the DBC's name for the id (drivers/rig.dbc on the config's
node ids, read by cantools), the lengths seen and how many frames had a length the DBC does not give.

replay sends a trace's frames with their recorded spacing (divided by --speed) against absolute
deadlines from one start; a wake-up late by more than HOLD_AFTER_S (a stalled VM, a busy machine)
moves the rest of the schedule later by as much: the frames keep their spacing, never a burst.
--only-master keeps what the rig sends (NMT, SYNC, the valve setpoints, its heartbeat, SDO requests
to its devices), chosen by id so that a dump (where every frame is received) works too. Error
frames are never sent. A replay that sent setpoints ends by sending every valve its safe command.
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import can

from controllers.types import ValveLayout
from drivers.bus import BusPort, open_bus
from drivers.devices import ValveAmplifier
from drivers.protocol import CanProtocol
from logs.can_trace import open_trace_writer, read_trace, trace_suffix
from rig.build import node_ids
from rig.config import ConfigError, RigConfig
from rig.loop import StopRequest
from rig.process import stop_on_signals

HOLD_AFTER_S = 2e-3       # a frame sent later than this behind its deadline shifts the rest of the replay
_RECV_POLL_S = 0.05       # how often a quiet dump looks at the stop request


def protocol_for(config: RigConfig) -> CanProtocol:
    return CanProtocol(node_ids(config.can.nodes))


# ------------------------------------------------------------------ dump

@dataclass
class IdCount:
    frames: int = 0
    first_s: float = math.nan
    last_s: float = math.nan
    lengths: Counter = field(default_factory=Counter)
    wrong_length: int = 0


@dataclass
class DumpSummary:
    ids: dict[tuple[str, int], IdCount] = field(default_factory=dict)   # (kind, id) -> counts
    names: dict[int, str] = field(default_factory=dict)
    expected_length: dict[int, int] = field(default_factory=dict)
    seconds: float = 0.0
    write_error: str | None = None

    @property
    def frames(self) -> int:
        return sum(c.frames for c in self.ids.values())

    def add(self, msg: can.Message) -> None:
        kind = "error" if msg.is_error_frame else "remote" if msg.is_remote_frame else (
            "ext" if msg.is_extended_id else "std")
        key = (kind, 0 if msg.is_error_frame else msg.arbitration_id)
        count = self.ids.get(key)
        if count is None:
            count = self.ids[key] = IdCount(first_s=msg.timestamp)
        count.frames += 1
        count.last_s = msg.timestamp
        length = msg.dlc if msg.is_remote_frame else len(msg.data)
        count.lengths[length] += 1
        expected = self.expected_length.get(msg.arbitration_id)
        if kind == "std" and expected is not None and length != expected:
            count.wrong_length += 1

    def rows(self) -> list[dict]:
        rows = []
        for (kind, ident), count in sorted(self.ids.items(), key=lambda item: (item[0][1], item[0][0])):
            span = count.last_s - count.first_s
            rate = (count.frames - 1) / span if count.frames > 1 and span > 0 else None
            name = self.names.get(ident, "") if kind == "std" else kind
            rows.append({"id": ident, "kind": kind, "name": name, "frames": count.frames, "rate_hz": rate,
                         "lengths": dict(sorted(count.lengths.items())), "expected_length":
                         self.expected_length.get(ident) if kind == "std" else None,
                         "wrong_length": count.wrong_length})
        return rows

    def table(self) -> str:
        lines = [f"{'id':>10}  {'name':<22} {'frames':>8} {'rate Hz':>9}  {'lengths':<12} wrong length"]
        for row in self.rows():
            ident = f"{row['id']:#05x}" if row["kind"] != "ext" else f"{row['id']:#010x}"
            if row["kind"] == "error":
                ident = "-"
            rate = f"{row['rate_hz']:.1f}" if row["rate_hz"] is not None else "-"
            lengths = ",".join(str(n) for n in row["lengths"])
            wrong = (f"{row['wrong_length']} (DBC: {row['expected_length']})" if row["wrong_length"] else
                     "0" if row["expected_length"] is not None else "-")
            lines.append(f"{ident:>10}  {row['name'] or '?':<22} {row['frames']:>8} {rate:>9}  {lengths:<12} {wrong}")
        lines.append(f"{self.frames} frames in {self.seconds:.2f} s, {len(self.ids)} ids"
                     + (f"; {sum(r['wrong_length'] for r in self.rows())} of a length the DBC does not give"
                        if any(r["wrong_length"] for r in self.rows()) else ""))
        return "\n".join(lines)


def _known_ids(protocol: CanProtocol) -> tuple[dict[int, str], dict[int, int]]:
    names = dict(protocol.name_of_id)
    lengths = {ident: codec.length for ident in names if (codec := protocol.codec_for_id(ident)) is not None}
    for role in ("encoder", "pressures", "valve_a", "valve_b"):   # CANopen SDO channels of the devices
        node = getattr(protocol.node_ids, role)
        names.setdefault(0x580 + node, f"SDO_reply_{role}")
        names.setdefault(0x600 + node, f"SDO_request_{role}")
    return names, lengths


def dump(config: RigConfig, out_path: str | Path, duration_s: float | None = None,
         stop: StopRequest | None = None, out: TextIO | None = None) -> DumpSummary:
    """Capture the configured bus into out_path until duration_s, a stop request or SIGINT/SIGTERM."""
    out = out or sys.stdout
    trace_suffix(out_path)
    stop = stop or StopRequest()
    summary = DumpSummary()
    summary.names, summary.expected_length = _known_ids(protocol_for(config))
    bus = open_bus(config.can.bus_kwargs())
    try:
        writer = open_trace_writer(out_path)
        print(f"capturing {_bus_name(config)} into {out_path} (sending nothing); Ctrl-C ends", file=out, flush=True)
        started = time.monotonic()
        end = started + duration_s if duration_s is not None else math.inf
        try:
            with stop_on_signals(stop.request):
                while stop.reason is None and (now := time.monotonic()) < end:
                    msg = bus.recv(min(_RECV_POLL_S, end - now))
                    if msg is None:
                        continue
                    summary.add(msg)
                    try:
                        writer.on_message_received(msg)
                    except OSError as exc:   # a full disk: the summary still comes, the file keeps what it has
                        summary.write_error = f"{out_path}: cannot write: {exc.strerror or exc}"
                        break
        finally:
            summary.seconds = time.monotonic() - started
            try:
                writer.stop()
            except OSError as exc:
                summary.write_error = summary.write_error or f"{out_path}: cannot write: {exc.strerror or exc}"
    finally:
        bus.shutdown()
    return summary


def _bus_name(config: RigConfig) -> str:
    bus = config.can.bus_kwargs()
    return f"{bus.get('interface') or 'default interface'} {bus.get('channel') or ''}".strip()


# ------------------------------------------------------------------ replay

@dataclass
class ReplaySummary:
    frames_in_trace: int
    frames_sent: int = 0
    frames_skipped: int = 0        # error frames, and with --only-master what the devices sent
    send_errors: int = 0
    holds: int = 0                 # wake-ups late by more than HOLD_AFTER_S: the schedule moved on
    held_s: float = 0.0
    lateness_s: list[float] = field(default_factory=list)
    seconds: float = 0.0
    safe_sent: bool = False
    stopped: str | None = None

    def line(self) -> str:
        late = sorted(self.lateness_s)
        p50 = statistics.median(late) * 1e6 if late else math.nan
        p99 = late[int(0.99 * (len(late) - 1))] * 1e6 if late else math.nan
        parts = [f"sent {self.frames_sent} of {self.frames_in_trace} frames in {self.seconds:.2f} s",
                 f"{self.frames_skipped} skipped", f"lateness p50 {p50:.0f} us p99 {p99:.0f} us",
                 f"{self.holds} hold(s) after a late wake-up ({self.held_s * 1e3:.1f} ms)",
                 f"{self.send_errors} send errors"]
        if self.safe_sent:
            parts.append("valves sent their safe command at the end")
        if self.stopped:
            parts.append(f"stopped by {self.stopped}")
        return ", ".join(parts)


def master_ids(protocol: CanProtocol, layout: ValveLayout) -> frozenset[int]:
    """What the rig sends: NMT, SYNC, its heartbeat, the setpoints, and SDO requests to its devices."""
    nodes = protocol.node_ids
    sdo = {0x600 + getattr(nodes, role) for role in ("encoder", "pressures", "valve_a", "valve_b")}
    return protocol.rig_tx_ids(layout) | sdo


def replay_frames(trace: Sequence[can.Message], only_ids: frozenset[int] | None) -> list[can.Message]:
    """The frames to send: no error frames; with only_ids, standard frames of those ids alone."""
    return [m for m in trace if not m.is_error_frame
            and (only_ids is None or (not m.is_extended_id and m.arbitration_id in only_ids))]


def replay(config: RigConfig, trace_path: str | Path, speed: float = 1.0, only_master: bool = False,
           stop: StopRequest | None = None, out: TextIO | None = None) -> ReplaySummary:
    """Send the trace's frames on the configured bus with their recorded spacing / speed."""
    out = out or sys.stdout
    if not speed > 0 or math.isinf(speed):
        raise ConfigError(f"--speed: must be a number > 0, got {speed:g}")
    trace = list(read_trace(trace_path))
    protocol = protocol_for(config)
    layout = ValveLayout(config.plant.valve.layout)
    frames = replay_frames(trace, master_ids(protocol, layout) if only_master else None)
    frames.sort(key=lambda m: m.timestamp)   # stable: frames of one instant keep their order
    summary = ReplaySummary(frames_in_trace=len(trace), frames_skipped=len(trace) - len(frames))
    setpoint_ids = set(protocol.ids.valve_setpoint[: layout.valve_count])
    stop = stop or StopRequest()
    port = BusPort(open_bus(config.can.bus_kwargs()))
    try:
        print(f"replaying {len(frames)} frames of {trace_path} on {_bus_name(config)} at {speed:g}x"
              + (" (only the rig's)" if only_master else ""), file=out, flush=True)
        with stop_on_signals(stop.request):
            send_on_schedule(port.send, frames, speed, stop, summary)
            if any(m.arbitration_id in setpoint_ids for m in frames[: summary.frames_sent]):
                safe = [ValveAmplifier(protocol, None, index).setpoint_frame(0.0, enable=False)
                        for index in range(layout.valve_count)]
                summary.safe_sent = all([port.send(frame) for frame in safe])
        summary.stopped = stop.reason
        summary.send_errors = port.health.send_errors
    finally:
        port.close()
    return summary


def send_on_schedule(send: Callable[[can.Message], object], frames: Sequence[can.Message], speed: float,
                     stop: StopRequest, summary: ReplaySummary, clock: Callable[[], float] = time.perf_counter,
                     sleep: Callable[[float], None] = time.sleep) -> None:
    """Each frame at start + (its timestamp - the first's) / speed; a stall shifts what is left (hold)."""
    if not frames:
        return
    t0 = frames[0].timestamp
    start = clock() + 0.01
    shift = 0.0
    for msg in frames:
        if stop.reason is not None:
            break
        due = start + shift + (msg.timestamp - t0) / speed
        now = clock()
        if due > now:
            sleep(due - now)
            now = clock()
        late = now - due
        if late > HOLD_AFTER_S:       # hold: the rest of the trace moves by the stall, no catch-up burst
            shift += late
            summary.holds += 1
            summary.held_s += late
            late = 0.0
        summary.lateness_s.append(max(late, 0.0))
        send(can.Message(arbitration_id=msg.arbitration_id, data=msg.data, dlc=msg.dlc,
                              is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                              is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch))
        summary.frames_sent += 1
    summary.seconds = clock() - start
