"""`rig run`: the loop on the wall clock against whatever answers on the configured bus.

Order of business: validate (done by the caller), refuse an unsafe trajectory,
claim the real-time options, open the log, bring the devices up, run, and on
every way out (end, trip, Ctrl-C, SIGTERM, a bug) put the valves safe and
close the log before returning.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from logs.record import CanFrame, CycleRecord, Event, EventLevel, LoopStats
from logs.sink import Sink, SinkSet
from rig import build
from rig.clock import SimulatedClock, WallClock, cpu_ticks, release_realtime, stolen_fraction
from rig.config import ConfigError, RigConfig
from rig.loop import RigLoop, StopRequest
from rig.outcome import RunOutcome, summarize_run
from rig.process import claim_realtime, stop_on_signals
from rig.rig_io import BusInUseError, DeviceReport
from rig.run_log import log_path_for


def run(
    config: RigConfig, duration_s: float | None = None, log_path: str | Path | None = None,
    write_log: bool = True, live_view: bool = False, progress: bool = True, restore_signals: bool = True,
    extra_sinks: Sequence[Sink] = (),
) -> RunOutcome:
    """restore_signals=False (the command line): SIGINT/SIGTERM are ignored once the run is safe
    and its log closed (see rig.process.stop_on_signals). extra_sinks: after the log and the live view
    (`build.sinks`); they are closed with them."""
    stop = StopRequest()
    rt = config.loop.realtime
    clock = SimulatedClock() if config.loop.lockstep else WallClock(spin_s=rt.spin_s)
    io = build.can_rig(config, clock)
    _open_bus(io)
    path = None
    try:
        if write_log and config.logging.enabled:
            path = log_path_for(config, "run", log_path)
        sinks = build.sinks(config, "run", log_path=path, live_view=live_view, extra=extra_sinks)
    except BaseException:
        io.close()   # nothing was armed: the bus was only opened
        raise
    reporter = _Progress(sinks, enabled=progress, period_s=config.loop.period_s)
    loop = build.rig_loop(config, io, clock, sinks=[*sinks, reporter], stop=stop, duration_s=duration_s)
    try:
        io.refuse_another_master()   # before real time: a refused master never competes with a running loop
    except BusInUseError:
        sinks.close()
        if path is not None:
            path.unlink(missing_ok=True)   # as for a bus the config cannot open: no log of a run that never was
        raise
    granted = claim_realtime(rt, "loop", lockstep=config.loop.lockstep)
    for note in (*io.notes, *granted.notes):
        reporter.warn(note)
    ticks = cpu_ticks()
    with stop_on_signals(lambda name: stop.request(f"e-stop: {name}"), restore_signals):
        try:
            result = loop.run()
        finally:
            release_realtime(granted)
            io.make_safe()
            device_report = io.close()
            sinks.close(_final_stats(loop, device_report))
    summary = summarize_run(result.records, result.events, config)
    summary.update(
        wall_s=result.wall_s,
        bus_load=device_report.bus_load,
        peak_bus_load=device_report.peak_bus_load,
        frames_bad=device_report.frames_bad,
        realtime=granted.summary(),
        cpu_stolen=stolen_fraction(ticks),
    )
    if path is not None:
        summary["log"] = str(path)
        if sinks.log is not None and sinks.log.failed:
            summary.update(_log_failure(sinks.log, path, config.loop.period_s))
    return RunOutcome(summary=summary, trip=result.trip, result=result, log_path=path)


def _open_bus(io) -> None:
    """The bus opens before the log and the loop: a bus the config cannot open is one line (exit 2), not a trip."""
    from drivers.bus import BusOpenError

    try:
        io.open()
    except BusOpenError as exc:
        raise ConfigError(f"can: {exc}") from None


def _log_failure(writer, path: Path, period_s: float) -> dict:
    """What the summary says when the log failed: why, what the file holds (read back), how soon the loop knew."""
    from rig.log_target import what_the_log_holds

    figures: dict = {"log_error": f"{writer.failed}; {what_the_log_holds(path)}"}
    failed_at, noticed_at = getattr(writer, "failed_at_s", None), getattr(writer, "noticed_at_s", None)
    if failed_at is not None and noticed_at is not None:
        figures["log_failure_noticed_after_s"] = noticed_at - failed_at
        figures["log_failure_noticed_after_periods"] = (noticed_at - failed_at) / period_s
    return figures


def _final_stats(loop: RigLoop, report: DeviceReport) -> LoopStats:
    records = loop.records
    lateness = np.array([r.lateness_s for r in records]) if records else np.zeros(1)
    compute = np.array([r.compute_s for r in records]) if records else np.zeros(1)
    return LoopStats(
        t_s=records[-1].t_s if records else 0.0, cycles=len(records), overruns=loop.overruns,
        frames_lost=sum(r.frames_missing for r in records), frames_bad=report.frames_bad,
        lateness_p50_s=float(np.percentile(lateness, 50)), lateness_p99_s=float(np.percentile(lateness, 99)),
        lateness_max_s=float(lateness.max()), compute_p50_s=float(np.percentile(compute, 50)),
        compute_p99_s=float(np.percentile(compute, 99)), bus_load=report.bus_load,
    )


class _Progress:
    """A sink: one line a second while running, and loop statistics to the logs at the same rate."""

    def __init__(self, logs: SinkSet, enabled: bool, period_s: float) -> None:
        self.logs = logs
        self.enabled = enabled
        self.every = max(1, int(round(1.0 / period_s)))
        self._lateness: list[float] = []
        self._max_error = 0.0
        self._lost = 0
        self._overruns = 0
        # numpy's first percentile costs ~6 ms (lazy set-up): pay it now, not as a stall one second into
        # the run (on the paper's cosine that is the velocity reversal, where stick-slip is most sensitive).
        np.percentile(np.zeros(self.every), (50, 99))

    @property
    def failed(self) -> str | None:
        return None

    def write_cycle(self, record: CycleRecord, frames: Sequence[CanFrame] = ()) -> None:
        self._lateness.append(record.lateness_s)
        error = abs(record.position_m - record.theta1_m)
        if error > self._max_error:
            self._max_error = error
        self._lost += record.frames_missing
        self._overruns += record.overrun
        if len(self._lateness) >= self.every:
            self._flush(record)

    def _flush(self, record: CycleRecord) -> None:
        lateness = np.array(self._lateness)
        (p50, p99), worst = np.percentile(lateness, (50, 99)), lateness.max()
        stats = LoopStats(
            t_s=record.t_s, cycles=record.cycle, overruns=self._overruns, frames_lost=self._lost,
            lateness_p50_s=float(p50), lateness_p99_s=float(p99), lateness_max_s=float(worst),
        )
        self.logs.write_stats(stats)
        if self.enabled:
            print(f"t {record.t_s:7.2f} s  max|e| {self._max_error * 1e3:6.2f} mm  lateness p50 {p50 * 1e6:6.0f} us "
                  f"p99 {p99 * 1e6:6.0f} us  overruns {self._overruns}  frames lost {self._lost}", file=sys.stderr)
        self._lateness.clear()

    def write_event(self, event: Event) -> None:
        if self.enabled or event.level >= EventLevel.ERROR:
            print(f"[{event.t_s:8.3f} s] {event.level.name.lower()}: {event.message}", file=sys.stderr)

    def write_stats(self, stats: LoopStats) -> None:
        pass   # it makes them

    def warn(self, message: str) -> None:
        print(f"warning: {message}", file=sys.stderr)

    def close(self) -> None:
        pass
