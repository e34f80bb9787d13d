"""Is another master on the bus? Listen before sending anything.

A second master on one bus (a second `rig run` started while one runs) re-configures the
devices under the first and trips it. So before its first frame a master listens for at
least two heartbeat periods: a SYNC, an NMT command, an SDO request to one of its devices
or a heartbeat of its own node id can only come from someone else then (nothing of ours
was sent yet, so a transport that echoes our frames back cannot show us our own).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import can

from drivers.bus import accept_only
from drivers.protocol import CanProtocol


def master_frame_names(protocol: CanProtocol, device_node_ids: Iterable[int] = ()) -> dict[int, str]:
    """The ids only a master sends, with what each one is (for the refusal's line)."""
    ids, rig = protocol.ids, protocol.node_ids.rig
    names = {ids.sync: "SYNC", ids.nmt: "NMT command",
             ids.heartbeat["rig"]: f"heartbeat of node {rig:#04x} (the master's own id)"}
    for node in sorted(set(device_node_ids)):
        names[0x600 + node] = f"SDO request to node {node:#04x}"
    return names


@dataclass
class MasterTraffic:
    """What was heard of the watched ids: a count and the first and last time of each."""

    names: Mapping[int, str]
    counts: dict[int, int] = field(default_factory=dict)
    first_s: dict[int, float] = field(default_factory=dict)
    last_s: dict[int, float] = field(default_factory=dict)

    def add(self, msg: can.Message, now_s: float) -> None:
        frame_id = msg.arbitration_id
        if frame_id not in self.names or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return
        self.counts[frame_id] = self.counts.get(frame_id, 0) + 1
        self.first_s.setdefault(frame_id, now_s)
        self.last_s[frame_id] = now_s

    def rate_hz(self, frame_id: int) -> float | None:
        """Frames per second between the first and the last one heard (None: one frame only)."""
        count, span = self.counts.get(frame_id, 0), self.last_s.get(frame_id, 0.0) - self.first_s.get(frame_id, 0.0)
        return (count - 1) / span if count > 1 and span > 0 else None

    def describe(self, listened_s: float) -> str | None:
        """One line naming every master frame heard (id, count, rate); None when there was none."""
        if not self.counts:
            return None
        parts = []
        for frame_id in sorted(self.counts):
            rate = self.rate_hz(frame_id)
            how_often = f"{rate:.0f} Hz" if rate is not None else "once"
            parts.append(f"{self.names[frame_id]} ({frame_id:#05x}) x{self.counts[frame_id]}, {how_often}")
        return (f"another master is on the bus: heard {'; '.join(parts)} in {listened_s:.2f} s "
                "of listening; nothing was sent")


def listen_for_master(bus: can.BusABC, names: Mapping[int, str], listen_s: float,
                      clock: Callable[[], float] = time.monotonic) -> str | None:
    """Listen listen_s seconds (sending nothing) for the master frames in `names`; the refusal's line or None.

    The bus receives only those ids meanwhile (kernel filters on SocketCAN); the caller sets its own
    filters afterwards. What queued while this process was held up (a loaded machine may not run it
    for the whole window) is read too, and rates come from the frames' receive timestamps. A bus that
    fails to receive ends the listening early (the run then fails on it).
    """
    traffic = MasterTraffic(names)
    accept_only(bus, names)
    start = clock()
    deadline = start + listen_s
    backlog = 0
    while backlog < MAX_BACKLOG:
        remaining = deadline - clock()
        try:
            msg = bus.recv(max(0.0, remaining))
        except (can.CanError, OSError, ValueError):
            break
        if msg is None:
            break     # the window is over (or, past it, nothing more had queued)
        traffic.add(msg, msg.timestamp if msg.timestamp > 0 else clock())
        backlog += remaining <= 0
    return traffic.describe(clock() - start)


MAX_BACKLOG = 10_000   # frames read past the window's end at most (a master's SYNCs keep coming)
