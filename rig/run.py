"""`rig run`: the loop on the wall clock against whatever answers on the configured bus.

Order of business: validate (done by the caller), refuse an unsafe trajectory,
claim the real-time options, open the log, bring the devices up, run, and on
every way out (end, trip, Ctrl-C, SIGTERM, a bug) put the valves safe and
close the log before returning.
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from controllers.types import ValveLayout
from drivers.protocol import NodeIds, Protocol
from logs.record import CycleRecord, Event, EventLevel, LoopStats
from rig import build
from rig.can_io import CanRig, CanRigSettings
from rig.clock import SimulatedClock, WallClock, apply_realtime, realtime_request, release_realtime
from rig.config import RigConfig
from rig.loop import RigLoop, StopRequest
from rig.run_log import log_path_for, open_run_log
from rig.safety import SafetySupervisor
from rig.simulate import RunOutcome, estimation_for_sensors, summarize_run


def can_rig(config: RigConfig) -> CanRig:
    nodes = config.can.nodes
    protocol = Protocol(NodeIds(rig=nodes.rig, encoder=nodes.encoder, pressures=nodes.pressures,
                                valve_a=nodes.valve_a, valve_b=nodes.valve_b))
    return CanRig(protocol, CanRigSettings(
        bus=config.can.bus_kwargs(),
        layout=ValveLayout(config.plant.valve.layout),
        encoder_zero_counts=config.calibration.encoder_zero_counts,
        heartbeat_timeout_s=config.safety.heartbeat_timeout_s,
        heartbeat_period_s=config.can.heartbeat_period_s,
        lockstep=config.loop.lockstep,
    ))


def run(
    config: RigConfig, duration_s: float | None = None, log_path: str | Path | None = None,
    write_log: bool = True, live_view: bool = False, progress: bool = True, restore_signals: bool = True,
) -> RunOutcome:
    trajectory = build.trajectory(config)
    settings = build.loop_settings(config, trajectory, duration_s)
    stop = StopRequest()
    io = can_rig(config)
    rt = config.loop.realtime
    clock = SimulatedClock() if config.loop.lockstep else WallClock(spin_s=rt.spin_s)
    writer = None
    path = None
    if write_log and config.logging.enabled:
        path = log_path_for(config, "run", log_path)
        writer = open_run_log(config, path, "run", in_process=False)
    reporter = _Progress(writer, enabled=progress, period_s=config.loop.period_s)
    loop = RigLoop(
        io=io, clock=clock, controller=build.controller(config), trajectory=trajectory,
        estimation=estimation_for_sensors(config), safety=SafetySupervisor(build.safety_limits(config)),
        settings=settings, sink=writer, stop=stop, on_event=reporter.event, on_progress=reporter.cycle,
    )
    if live_view:
        loop.on_progress = reporter.with_live_view(config)
    granted = apply_realtime(realtime_request(rt, "loop"))
    for note in granted.notes:
        reporter.warn(note)
    with _stop_on_signals(stop, restore_signals):
        try:
            result = loop.run()
        finally:
            release_realtime(granted)
            io.make_safe()
            device_report = io.close()
            reporter.close()
            if writer is not None:
                writer.write_stats(_final_stats(loop, device_report))
                writer.close()
    summary = summarize_run(result.records, result.events, config)
    summary.update(
        wall_s=result.wall_s,
        bus_load=device_report.bus_load,
        frames_bad=device_report.frames_bad,
        realtime=granted.summary(),
    )
    if path is not None:
        summary["log"] = str(path)
        if writer is not None and writer.failed:
            summary["log_error"] = writer.failed
    return RunOutcome(summary=summary, trip=result.trip, result=result, log_path=path)


def _final_stats(loop: RigLoop, report) -> LoopStats:
    records = loop.records
    lateness = np.array([r.lateness_s for r in records]) if records else np.zeros(1)
    compute = np.array([r.compute_s for r in records]) if records else np.zeros(1)
    return LoopStats(
        t_s=records[-1].t_s if records else 0.0, cycles=len(records), overruns=loop._overruns,
        frames_lost=sum(r.frames_missing for r in records), frames_bad=report.frames_bad,
        lateness_p50_s=float(np.percentile(lateness, 50)), lateness_p99_s=float(np.percentile(lateness, 99)),
        lateness_max_s=float(lateness.max()), compute_p50_s=float(np.percentile(compute, 50)),
        compute_p99_s=float(np.percentile(compute, 99)), bus_load=report.bus_load,
    )


@contextmanager
def _stop_on_signals(stop: StopRequest, restore: bool) -> Iterator[None]:
    """SIGINT/SIGTERM request a stop; the loop takes the safe path itself.

    A second Ctrl-C only repeats the request. With restore=False (the command line)
    the signals are ignored once the run is safe and its log closed: Python resets its
    own handlers to the default while the interpreter shuts down, and a late Ctrl-C
    there would otherwise kill the process with the signal instead of the trip's exit code.
    """

    def handler(signum: int, _frame: Any) -> None:
        stop.request(f"e-stop: {signal.Signals(signum).name}")

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old if restore else signal.SIG_IGN)


class _Progress:
    """One line a second while running; loop statistics to the log at the same rate."""

    def __init__(self, writer, enabled: bool, period_s: float) -> None:
        self.writer = writer
        self.enabled = enabled
        self.every = max(1, int(round(1.0 / period_s)))
        self._lateness: list[float] = []
        self._max_error = 0.0
        self._lost = 0
        self._overruns = 0
        self._live = None
        # numpy's first percentile costs ~6 ms (lazy set-up): pay it now, not as a stall one second into
        # the run (on the paper's cosine that is the velocity reversal, where stick-slip is most sensitive).
        np.percentile(np.zeros(self.every), (50, 99))

    def cycle(self, record: CycleRecord) -> None:
        self._lateness.append(record.lateness_s)
        error = abs(record.position_m - record.theta1_m)
        if error > self._max_error:
            self._max_error = error
        self._lost += record.frames_missing
        self._overruns += record.overrun
        if len(self._lateness) >= self.every:
            self._flush(record)

    def with_live_view(self, config: RigConfig):
        from logs.live import LiveView

        self._live = LiveView(application_id="rig-run")
        live = self._live

        def cycle(record: CycleRecord) -> None:
            self.cycle(record)
            live.log_cycle(record)

        return cycle

    def _flush(self, record: CycleRecord) -> None:
        lateness = np.array(self._lateness)
        (p50, p99), worst = np.percentile(lateness, (50, 99)), lateness.max()
        if self.writer is not None:
            self.writer.write_stats(LoopStats(
                t_s=record.t_s, cycles=record.cycle, overruns=self._overruns, frames_lost=self._lost,
                lateness_p50_s=float(p50), lateness_p99_s=float(p99), lateness_max_s=float(worst),
            ))
        if self.enabled:
            print(f"t {record.t_s:7.2f} s  max|e| {self._max_error * 1e3:6.2f} mm  lateness p50 {p50 * 1e6:6.0f} us "
                  f"p99 {p99 * 1e6:6.0f} us  overruns {self._overruns}  frames lost {self._lost}", file=sys.stderr)
        self._lateness.clear()

    def event(self, event: Event) -> None:
        if self.enabled or event.level >= EventLevel.ERROR:
            print(f"[{event.t_s:8.3f} s] {event.level.name.lower()}: {event.message}", file=sys.stderr)

    def warn(self, message: str) -> None:
        print(f"warning: {message}", file=sys.stderr)

    def close(self) -> None:
        if self._live is not None:
            self._live.close()
