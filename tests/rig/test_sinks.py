"""build.sinks: one function makes the sinks of every mode; rig simulate goes through it.

The simulation's log is written when the run ends (logs.writer.DeferredLog), with the same
records the loop produced; extra sinks get every cycle as it is simulated."""

from __future__ import annotations

from pathlib import Path

import pytest

from logs.reader import read_run
from logs.record import CycleRecord, Event, EventLevel, LoopStats
from logs.sink import MemorySink, SinkSet
from logs.writer import DeferredLog, LogOpenError
from rig import build
from rig.config import load_config
from rig.simulate import simulate

PAPER = Path(__file__).resolve().parents[2] / "configs" / "paper.yaml"
SHORT = ["trajectory.duration_s=0.2", "trajectory.hold_s=0", "trajectory.approach.enabled=false"]


def test_simulate_hands_every_cycle_to_an_extra_sink_and_writes_the_same_cycles_to_its_log(tmp_path: Path) -> None:
    config = load_config(PAPER, SHORT)
    extra = MemorySink()
    outcome = simulate(config, log_path=tmp_path / "run.mcap", extra_sinks=[extra])

    assert extra.closed
    assert extra.cycles == outcome.result.records and len(extra.cycles) > 100
    assert extra.events == outcome.result.events
    run = read_run(tmp_path / "run.mcap")
    assert run.n_cycles == len(extra.cycles)
    assert list(run.cycles["t_s"]) == [r.t_s for r in extra.cycles]
    assert outcome.summary["log"] == str(tmp_path / "run.mcap") and outcome.log_path == tmp_path / "run.mcap"


def test_each_widened_limit_is_a_warning_in_the_log(tmp_path: Path) -> None:
    config = load_config(PAPER, [*SHORT, "safety.widen=[following_error_m]", "safety.following_error_m=0.5"])
    assert config.widened_limits()
    simulate(config, log_path=tmp_path / "run.mcap")
    widened = [e for e in read_run(tmp_path / "run.mcap").events if e.kind == "safety.widen"]
    assert [e.message for e in widened] == config.widened_limits()
    assert all(e.level == EventLevel.WARNING for e in widened)


def test_a_simulation_log_that_cannot_be_opened_leaves_the_run_and_says_so(tmp_path: Path) -> None:
    config = load_config(PAPER, SHORT)
    (tmp_path / "run.mcap").mkdir()                     # a directory where the file should go
    outcome = simulate(config, log_path=tmp_path / "run.mcap")
    assert outcome.trip is None and outcome.summary["cycles"] > 0
    assert "log" not in outcome.summary and outcome.log_path is None
    assert "cannot create log" in outcome.summary["log_error"] and "\n" not in outcome.summary["log_error"]


def test_a_deferred_log_writes_nothing_before_it_closes_and_replays_in_order() -> None:
    written = MemorySink()
    opened: list[bool] = []

    def open_writer():
        opened.append(True)
        return written

    log = DeferredLog(open_writer)   # type: ignore[arg-type] - any sink takes the replay
    event = Event(0.0, EventLevel.INFO, "state", "ARMED")
    record = CycleRecord(t_s=0.001, cycle=1)
    log.write_event(event)
    log.write_cycle(record)
    log.write_stats(LoopStats(t_s=0.001, cycles=1, overruns=0, frames_lost=0))
    assert not opened and log.failed is None and not written.cycles
    log.close()
    assert opened and written.events == [event] and written.cycles == [record] and len(written.stats) == 1
    assert written.closed and log.failed is None


def test_a_deferred_log_that_cannot_open_fails_with_one_line() -> None:
    def refuse():
        raise LogOpenError("cannot create log: log disk full (No space left on device): x.mcap")

    log = DeferredLog(refuse)
    log.write_cycle(CycleRecord(t_s=0.0, cycle=0))
    log.close()
    assert log.failed == "cannot create log: log disk full (No space left on device): x.mcap"


def test_a_sink_whose_close_raises_does_not_keep_the_others_open() -> None:
    class Broken(MemorySink):
        def close(self) -> None:
            raise OSError("boom")

    first, last = Broken(), MemorySink()
    with pytest.raises(OSError, match="boom"):
        SinkSet([first, last]).close(LoopStats(t_s=1.0, cycles=1, overruns=0, frames_lost=0))
    assert last.closed and len(first.stats) == len(last.stats) == 1


def test_each_mode_has_its_log_writing_and_an_unknown_mode_is_refused(tmp_path: Path) -> None:
    config = load_config(PAPER, SHORT)
    assert isinstance(build.sinks(config, "simulate", log_path=tmp_path / "a.mcap").log, DeferredLog)
    commission = build.sinks(config, "commission-valve", log_path=tmp_path / "b.mcap")
    assert type(commission.log).__name__ == "InProcessLogWriter"
    commission.close()
    extra = MemorySink()
    none = build.sinks(config, "run", extra=[extra])
    assert none.log is None and list(none) == [extra]
    with pytest.raises(ValueError, match="unknown mode 'fly'"):
        build.sinks(config, "fly")
