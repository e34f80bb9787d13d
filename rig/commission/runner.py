"""Runs commissioning steps in order, merging each result into the calibration file as it ends."""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from rig.commission import calibration
from rig.commission.session import CommissionError, Session
from rig.commission.steps import StepResult, run_step
from rig.config import RigConfig, load_config
from rig.rig_io import RigIOError


@dataclass
class CommissionOutcome:
    results: list[StepResult] = field(default_factory=list)
    error: str | None = None
    calibration_path: Path | None = None
    calibration: dict = field(default_factory=dict)


def load(config_path: str | Path, overrides: list[str], calibration_path: Path) -> RigConfig:
    return load_config(config_path, overrides, calibration_path if calibration_path.exists() else None)


def commission(config_path: str | Path, overrides: list[str], steps: list[str], calibration_path: Path,
               sim: bool = False, assume_yes: bool = False, progress: bool = True, report_dir: Path | None = None,
               session: Session | None = None, out=None,
               on_step: Callable[[CommissionOutcome, list[str]], None] | None = None) -> CommissionOutcome:
    """on_step(outcome so far, the steps still to come): after each step that completed (its calibration
    merged), e.g. for a report as the commissioning goes (the service's job page)."""
    from rig.clock import outside_realtime, release_realtime
    from rig.process import claim_realtime, stop_on_signals

    out = out or sys.stdout
    config = load(config_path, overrides, calibration_path)
    session = session or Session(config, sim=sim, assume_yes=assume_yes, progress=progress)
    outcome = CommissionOutcome(calibration_path=calibration_path)
    if not sim:
        from rig.bus_scan import refuse_another_master_on_bus
        from rig.rig_io import BusInUseError

        try:   # before real time: a refused commissioning never competes with the loop of a run going on
            refuse_another_master_on_bus(config)
        except BusInUseError as exc:
            outcome.error = str(exc)
            return outcome
    # As rig run: the loop's real-time options (nothing but the gc in lockstep or in process).
    granted = claim_realtime(config.loop.realtime, "loop", lockstep=config.loop.lockstep or sim)
    for note in granted.notes:
        print(f"warning: {note}", file=sys.stderr)
    def between_steps(so_far: CommissionOutcome, still_to_come: list[str]) -> None:
        if on_step is not None:
            with outside_realtime(granted):   # no cycle runs: a report's plots at the loop's priority would not do
                on_step(so_far, still_to_come)

    try:
        with stop_on_signals(lambda name: session.request_stop(f"e-stop: {name}")):
            _run_steps(steps, session, outcome, config_path, overrides, calibration_path, out, between_steps)
    finally:
        release_realtime(granted)
    if outcome.error is None:
        print(f"calibration: {calibration_path}", file=out)
    if report_dir is not None:
        from rig.commission.report import write_report

        page = write_report(report_dir, outcome, config_path)
        print(f"report: {page}", file=out)
    return outcome


def _run_steps(steps: list[str], session: Session, outcome: CommissionOutcome, config_path: str | Path,
               overrides: list[str], calibration_path: Path, out,
               on_step: Callable[[CommissionOutcome, list[str]], None]) -> None:
    for index, name in enumerate(steps):
        print(f"== commission {name}", file=out, flush=True)
        try:
            result = run_step(name, session)
        except (CommissionError, RigIOError) as exc:
            outcome.error = str(exc)
            return
        outcome.results.append(result)
        outcome.calibration = calibration.merge_step(calibration_path, name, result.overlay, result.measurements)
        print(format_result(result), file=out, flush=True)
        # The next step works with everything found so far (--set still wins).
        session.replace_config(load(config_path, overrides, calibration_path))
        if index + 1 < len(steps):
            on_step(outcome, steps[index + 1:])


def format_result(result: StepResult) -> str:
    lines = []
    for title, headers, rows in result.tables:
        lines.append(f"  {title}")
        widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) if rows else len(str(h)) for i, h in enumerate(headers)]
        lines.append("    " + "  ".join(str(h).ljust(w) for h, w in zip(headers, widths, strict=True)))
        for row in rows:
            lines.append("    " + "  ".join(str(v).ljust(w) for v, w in zip(row, widths, strict=True)))
    return "\n".join(lines)
