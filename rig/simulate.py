"""`rig simulate`: the loop, the controller and the plant model in one process, simulated clock."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

from logs.sink import Sink
from rig import build
from rig.clock import SimulatedClock
from rig.config import RigConfig
from rig.loop import StopRequest
from rig.outcome import RunOutcome, summarize_run


def simulate(config: RigConfig, log_path: str | Path | None = None, write_log: bool = False,
             stop: StopRequest | None = None, extra_sinks: Sequence[Sink] = ()) -> RunOutcome:
    """Run the configured case on the model; the returned summary has the keys of `rig run --json`.

    The log (at log_path, or where logging.* puts it when write_log) is written when the run ends
    (`build.sinks`' simulate mode): one that cannot be written is `log_error` in the summary, what
    the file still holds said. extra_sinks get every cycle as it is simulated.
    stop: polled once per cycle (the command line sets it on Ctrl-C: the run ends as an e-stop, as
    `rig run` does, and its summary and log are kept)."""
    path = None
    if write_log or log_path is not None:
        from rig.run_log import log_path_for

        path = log_path_for(config, "simulate", log_path)
    sinks = build.sinks(config, "simulate", log_path=path, extra=extra_sinks)
    loop = build.rig_loop(config, build.simulated_rig(config), SimulatedClock(), sinks=list(sinks), stop=stop)
    wall_start = time.perf_counter()
    try:
        result = loop.run()
    finally:
        wall_s = time.perf_counter() - wall_start
        sinks.close()
    summary = summarize_run(result.records, result.events, config)
    summary["wall_s"] = wall_s
    summary["real_time_factor"] = summary["simulated_s"] / wall_s if wall_s > 0 else float("inf")
    if path is not None:
        failed = sinks.log.failed if sinks.log is not None else None
        if failed:
            from rig.log_target import what_the_log_holds

            summary["log_error"] = f"{failed}; {what_the_log_holds(path)}"
        else:
            summary["log"] = str(path)
    return RunOutcome(summary=summary, trip=result.trip, result=result, log_path=path if "log" in summary else None)
