"""Where a run's records go: one protocol for every sink, as python-can's `Listener` is for a Notifier.

The loop hands each cycle (with its CAN frames), each event and the loop statistics to
every sink of its list, in order. The sinks: the MCAP writers (`logs.writer`), the live
Rerun view (`logs.live`), the memory buffer below (tests, tools that want the records).
A sink must not block the loop: the MCAP writer hands its bytes to another process,
the live view to a thread. `failed` is read every cycle: a sink that cannot go on
(disk full) says why and the loop trips.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from logs.record import CanFrame, CycleRecord, Event, LoopStats


@runtime_checkable
class Sink(Protocol):
    """What the loop (and whoever owns the sink: `close`) calls."""

    @property
    def failed(self) -> str | None:
        """None while all is well, else one line saying why the sink cannot go on."""
        ...

    def write_cycle(self, record: CycleRecord, frames: Sequence[CanFrame] = ()) -> None: ...

    def write_event(self, event: Event) -> None: ...

    def write_stats(self, stats: LoopStats) -> None: ...

    def close(self) -> None: ...


@dataclass
class MemorySink:
    """Keeps everything in lists (cycles, their frames, events, statistics)."""

    cycles: list[CycleRecord] = field(default_factory=list)
    frames: list[CanFrame] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    stats: list[LoopStats] = field(default_factory=list)
    closed: bool = False

    @property
    def failed(self) -> str | None:
        return None

    def write_cycle(self, record: CycleRecord, frames: Sequence[CanFrame] = ()) -> None:
        self.cycles.append(record)
        self.frames.extend(frames)

    def write_event(self, event: Event) -> None:
        self.events.append(event)

    def write_stats(self, stats: LoopStats) -> None:
        self.stats.append(stats)

    def close(self) -> None:
        self.closed = True
