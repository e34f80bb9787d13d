"""The live sink in a job's child: what the pages' strip charts get from the loop's cycles (no pipe, no
clock: a recorded link and cycle records)."""

from __future__ import annotations

from typing import Any

from logs.record import CycleRecord, LoopState
from rig.service.child import LIVE_SAMPLE_HZ, LiveSink


class RecordedLink:
    def __init__(self) -> None:
        self.live_messages: list[dict[str, Any]] = []
        self.told: list[dict[str, Any]] = []

    def live(self, message: dict[str, Any]) -> None:
        self.live_messages.append(message)

    def tell(self, message: dict[str, Any]) -> None:
        self.told.append(message)


def cycles(sink: LiveSink, seconds: float, period_s: float = 1e-3) -> None:
    for cycle in range(round(seconds / period_s)):
        sink.write_cycle(CycleRecord(cycle=cycle, t_s=cycle * period_s, state=int(LoopState.RUN),
                                     theta1_m=0.01, position_m=0.0105))


def test_a_second_of_cycles_reaches_the_charts_in_at_least_20_batches_at_the_sample_rate() -> None:
    link = RecordedLink()
    sink = LiveSink(link, period_s=1e-3)    # type: ignore[arg-type]
    cycles(sink, 1.0)
    batches = [m for m in link.live_messages if m["type"] == "cycles"]
    assert len(batches) >= 20                                  # the issue's >= 20 Hz redraw
    samples = [s for b in batches for s in b["samples"]]
    assert len(samples) == LIVE_SAMPLE_HZ
    t_s, error = samples[1][0], samples[1][3]
    assert abs(t_s - 1.0 / LIVE_SAMPLE_HZ) < 1e-9 and abs(error - 0.0005) < 1e-9   # position - reference


def test_the_first_terminal_record_says_safe_once_after_the_samples_before_it() -> None:
    link = RecordedLink()
    sink = LiveSink(link, period_s=1e-3)    # type: ignore[arg-type]
    cycles(sink, 0.03)                      # less than a batch: still held
    sink.write_cycle(CycleRecord(cycle=30, t_s=0.03, state=int(LoopState.STOP)))
    sink.write_cycle(CycleRecord(cycle=31, t_s=0.031, state=int(LoopState.STOP)))
    assert [m["type"] for m in link.told] == ["safe"] and link.told[0]["why"] == "STOP"
    assert sum(len(m["samples"]) for m in link.live_messages if m["type"] == "cycles") == 2   # flushed first
