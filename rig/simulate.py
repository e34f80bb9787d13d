"""`rig simulate`: the loop, the controller and the plant model in one process, simulated clock."""

from __future__ import annotations

import time
from pathlib import Path

from rig import build
from rig.clock import SimulatedClock
from rig.config import RigConfig
from rig.loop import LoopResult, StopRequest
from rig.outcome import RunOutcome, summarize_run


def simulate(config: RigConfig, log_path: str | Path | None = None, write_log: bool = False,
             stop: StopRequest | None = None) -> RunOutcome:
    """Run the configured case on the model; the returned summary has the keys of `rig run --json`.

    stop: polled once per cycle (the command line sets it on Ctrl-C: the run ends as an e-stop, as
    `rig run` does, and its summary and log are kept)."""
    loop = build.rig_loop(config, build.simulated_rig(config), SimulatedClock(), stop=stop)
    wall_start = time.perf_counter()
    result = loop.run()
    wall_s = time.perf_counter() - wall_start
    summary = summarize_run(result.records, result.events, config)
    summary["wall_s"] = wall_s
    summary["real_time_factor"] = summary["simulated_s"] / wall_s if wall_s > 0 else float("inf")
    written = None
    if write_log or log_path is not None:
        written = _write_log(config, result, log_path)
        summary["log"] = str(written)
    return RunOutcome(summary=summary, trip=result.trip, result=result, log_path=written)


def _write_log(config: RigConfig, result: LoopResult, log_path: str | Path | None) -> Path:
    from rig.run_log import write_simulation_log

    return write_simulation_log(config, result, log_path)
