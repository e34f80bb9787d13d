"""Heartbeats of an emulated device: its producer (0x1017) and the valves' consumer of the rig's (0x1016)."""

from __future__ import annotations

import math

from drivers.protocol import NmtState

VALID_STATES = frozenset(int(s) for s in NmtState)   # 0 boot-up, 4 stopped, 5 operational, 127 pre-operational


class HeartbeatProducer:
    """Sends every period_s (0: never) on an absolute schedule; after a stall it restarts from now."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.next_s = math.inf

    def set_period(self, period_s: float) -> None:
        """A new 0x1017: the next heartbeat goes at once, then every period_s (0: none)."""
        self.period_s = period_s
        self.next_s = -math.inf if period_s > 0 else math.inf

    def restart(self, now_s: float) -> None:
        self.next_s = now_s + self.period_s if self.period_s > 0 else math.inf

    def due(self, now_s: float) -> bool:
        if now_s < self.next_s:
            return False
        following = self.next_s + self.period_s
        self.next_s = following if following > now_s else now_s + self.period_s
        return True


class HeartbeatConsumer:
    """CiA 301 heartbeat consumer for one producer node.

    Armed by the first valid heartbeat (a frame whose state byte is an NMT state);
    `expired` is True once per loss, and the next heartbeat arms it again.
    timeout_s 0 (or node 0) disables it.
    """

    def __init__(self, node_id: int, timeout_s: float) -> None:
        self.node_id = node_id
        self.timeout_s = timeout_s
        self.last_s: float | None = None
        self.invalid = 0

    @classmethod
    def from_entry(cls, entry: int) -> HeartbeatConsumer:
        consumer = cls(0, 0.0)
        consumer.configure(entry)
        return consumer

    def configure(self, entry: int) -> None:
        """An 0x1016 sub-entry: producer node id in bits 16-23, time in ms in bits 0-15."""
        self.node_id = (entry >> 16) & 0x7F
        self.timeout_s = (entry & 0xFFFF) / 1000.0
        self.last_s = None

    @property
    def entry(self) -> int:
        return (self.node_id << 16) | round(self.timeout_s * 1000)

    @property
    def enabled(self) -> bool:
        return self.node_id != 0 and self.timeout_s > 0

    def heard(self, data: bytes | bytearray, now_s: float) -> bool:
        if len(data) != 1 or data[0] not in VALID_STATES:
            self.invalid += 1
            return False
        self.last_s = now_s
        return True

    def expired(self, now_s: float) -> bool:
        last = self.last_s
        if last is None or not self.enabled or now_s - last <= self.timeout_s:
            return False
        self.last_s = None   # reported; the next heartbeat arms it again
        return True
