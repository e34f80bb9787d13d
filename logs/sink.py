"""Where a run's records go: one protocol for every sink, as python-can's `Listener` is for a Notifier.

The loop hands each cycle (with its CAN frames), each event and the loop statistics to
every sink of its list, in order. The sinks: the MCAP writers (`logs.writer`), the live
Rerun view (`logs.live`), the memory buffer below (tests, tools that want the records).
A sink must not block the loop: the MCAP writer hands its bytes to another process,
the live view to a thread. `failed` is read every cycle: a sink that cannot go on
(disk full) says why and the loop trips.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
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


class SinkSet:
    """The sinks of one run, in the order the loop calls them (the log first), and who closes them.

    Made by `rig.build.sinks` for every mode; iterating gives the loop's list. `log` is the MCAP
    writer (None: the run keeps no log) so the mode can ask it after the run why it failed."""

    def __init__(self, sinks: Sequence[Sink], log: Sink | None = None, log_path: Path | None = None) -> None:
        self.sinks = tuple(sinks)
        self.log = log
        self.log_path = log_path

    def __iter__(self) -> Iterator[Sink]:
        return iter(self.sinks)

    def write_stats(self, stats: LoopStats) -> None:
        for sink in self.sinks:
            sink.write_stats(stats)

    def close(self, final: LoopStats | None = None) -> None:
        """The run's last statistics to each sink, then each closed; one sink's error closes the others first."""
        error: BaseException | None = None
        for sink in self.sinks:
            try:
                if final is not None:
                    sink.write_stats(final)
                sink.close()
            except BaseException as exc:  # noqa: BLE001 - re-raised once every sink is closed
                error = error or exc
        if error is not None:
            raise error
