"""Run a plan's cases, serially or on Dask, and judge them.

Parallel only where cases cannot disturb each other: simulations (each its own
process state on a worker) and emulator cases that get a private network
namespace each (udp_multicast). Cases on one shared bus (a SocketCAN channel,
the bus target) run one after the other in this process, whatever --workers says.
Every case carries its own seeds in its config, so a case gives the same figures
on any worker as in the serial run.
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TextIO

from rig.config import ConfigError
from rig.testplan.plan import Case
from rig.testplan.targets import RunOptions, case_config, isolated_bus, run_case
from rig.testplan.verdict import CaseResult, Verdict, judge, show


@dataclass(frozen=True)
class Parallelism:
    workers: int = 0                # > 0: a LocalCluster of this many worker processes on 127.0.0.1
    scheduler: str | None = None    # tcp://HOST:PORT of a running Dask scheduler

    @property
    def wanted(self) -> bool:
        return self.workers > 0 or self.scheduler is not None


def can_run_in_parallel(case: Case, options: RunOptions) -> bool:
    if options.target == "sim":
        return True
    if options.target == "bus" or case.realtime:
        return False      # one shared bus; a real-time run competes with any other for the CPUs
    try:
        return isolated_bus(case_config(case, options.target))
    except ConfigError:
        return False      # run_case reports it, in order


def run_cases(
    cases: Sequence[Case], options: RunOptions, parallelism: Parallelism = Parallelism(),
    progress: TextIO | None = None,
) -> list[CaseResult]:
    """Every case's result, judged, in plan order."""
    report = _progress_printer(progress, len(cases))
    results: list[CaseResult] = []
    parallel = [c for c in cases if parallelism.wanted and can_run_in_parallel(c, options)]
    serial = [c for c in cases if c not in parallel]
    if parallel:
        with dask_client(parallelism) as client:
            results += _run_on_dask(client, parallel, options, report)
    if serial and parallelism.wanted and progress is not None:
        print(f"rig test: {len(serial)} case(s) share a bus or run in real time: one after the other", file=progress)
    for case in serial:
        result = run_case(case, options)
        report(result, case)
        results.append(result)
    results.sort(key=lambda r: r.index)
    return judge_all(results, cases)


def judge_all(results: list[CaseResult], cases: Sequence[Case]) -> list[CaseResult]:
    figures = {r.name: r.summary for r in results if r.error is None and r.skipped is None}
    by_name = {c.name: c for c in cases}
    for result in results:
        judge(result, by_name[result.name].criteria, figures)
    return results


@contextmanager
def dask_client(parallelism: Parallelism) -> Iterator[Any]:
    """A Client on a fresh LocalCluster (127.0.0.1, no dashboard) or on the given scheduler."""
    from distributed import Client, LocalCluster

    if parallelism.scheduler:
        with Client(parallelism.scheduler, timeout="20s") as client:
            yield client
        return
    import dask

    # The workers' statistical profiler samples every 10 ms: CPU our cases need on a shared machine.
    with dask.config.set({"distributed.worker.profile.enabled": False}):
        cluster = LocalCluster(n_workers=parallelism.workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None, silence_logs=logging.ERROR)
        try:
            with Client(cluster) as client:
                yield client
        finally:
            cluster.close()


def _run_on_dask(client: Any, cases: Sequence[Case], options: RunOptions,
                 report: Callable[[CaseResult, Case], None]) -> list[CaseResult]:
    from distributed import as_completed

    futures = client.map(run_case, list(cases), options=options, pure=False)
    case_of = {future.key: case for future, case in zip(futures, cases, strict=True)}
    results = []
    for future in as_completed(futures):
        case = case_of[future.key]
        try:
            result = future.result()
        except Exception as exc:  # noqa: BLE001 - a worker that cannot run the case (e.g. project not installed)
            result = CaseResult(name=case.name, scenario=case.scenario, index=case.index, target=options.target,
                                matrix_values=case.matrix_values, error=f"dask worker: {exc!r}")
        report(result, case)
        results.append(result)
    return results


def _progress_printer(out: TextIO | None, total: int) -> Callable[[CaseResult, Case], None]:
    done = 0
    figures: dict[str, dict[str, Any]] = {}

    def report(result: CaseResult, case: Case) -> None:
        nonlocal done
        done += 1
        if out is None:
            return
        figures[result.name] = result.summary
        needs_others = any(b.of for b in case.criteria.bounds().values())
        if needs_others and result.error is None and result.skipped is None:
            verdict = "ran"
        else:
            verdict = judge(_copy(result), case.criteria, figures).verdict.value
        print(f"[{done:>{len(str(total))}}/{total}] {verdict.upper():<7} {result.name}  {_figures_line(result)}"
              f"  ({result.wall_s:.1f} s)", file=out, flush=True)

    return report


def _copy(result: CaseResult) -> CaseResult:
    return copy.copy(result)   # the progress line's verdict must not set the final one


def _figures_line(result: CaseResult) -> str:
    if result.skipped:
        return f"skipped: {result.skipped}"
    if result.error:
        return f"error: {result.error.splitlines()[0]}"
    s = result.summary
    line = f"max|e| {show('max_abs_error_m', s.get('max_abs_error_m'))}  rms {show('rms_error_m', s.get('rms_error_m'))}"
    return line + (f"  TRIP {result.trip}" if result.trip else "")


# ------------------------------------------------------------------- the table


TABLE_COLUMNS = (("max_abs_error_m", "max|e|"), ("rms_error_m", "rms e"), ("stuck_time_s", "stuck"),
                 ("frames_lost", "lost"))


def table_rows(results: Sequence[CaseResult]) -> list[list[str]]:
    rows = [["case", "verdict", *(label for _, label in TABLE_COLUMNS), "trip", "failed criteria"]]
    for r in results:
        figures = [show(key, r.summary.get(key)) if r.summary else "" for key, _ in TABLE_COLUMNS]
        failed = "; ".join(c.describe() for c in r.failed_checks) if r.verdict != Verdict.SKIPPED else (r.skipped or "")
        trip = r.trip or ("-" if r.summary else "")
        rows.append([r.name, r.verdict.value.upper(), *figures, _clip(trip, 60), failed])
    return rows


def format_table(results: Sequence[CaseResult]) -> str:
    rows = table_rows(results)
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]) - 1)]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row[:-1], widths, strict=True)) + "  " + row[-1] for row in rows]
    lines.insert(1, "-" * min(160, max(len(line) for line in lines)))
    counts = count(results)
    lines.append(f"{counts['tests']} cases: {counts['passed']} passed, {counts['failed']} failed, "
                 f"{counts['errors']} errors, {counts['skipped']} skipped")
    return "\n".join(line.rstrip() for line in lines)


def count(results: Sequence[CaseResult]) -> dict[str, int]:
    verdicts = [r.verdict for r in results]
    return {"tests": len(verdicts), "passed": verdicts.count(Verdict.PASS), "failed": verdicts.count(Verdict.FAIL),
            "errors": verdicts.count(Verdict.ERROR), "skipped": verdicts.count(Verdict.SKIPPED)}


def _clip(text: str, width: int) -> str:
    return text if len(text) <= width else text[: width - 3] + "..."
