"""Criteria against a run's figures: one line per criterion, measured and limit, and the verdict."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from rig.testplan.plan import Bound, Criteria


class Verdict(StrEnum):
    PASS = "pass"
    FAIL = "fail"
    ERROR = "error"      # the case did not run to an outcome (a crash, a timeout): a bug or a broken setup
    SKIPPED = "skipped"  # not for this target (e.g. faults without the emulator)


@dataclass(frozen=True)
class Check:
    """One criterion's outcome; `message` says what was measured against which limit."""

    name: str
    passed: bool
    message: str

    def describe(self) -> str:
        """The message, led by the criterion's name (bound messages already start with it)."""
        return self.message if self.message.startswith(self.name) else f"{self.name}: {self.message}"


@dataclass
class CaseResult:
    """What a target returns for one case (picklable: it travels back from Dask workers)."""

    name: str
    scenario: str
    index: int
    target: str
    summary: dict[str, Any] = field(default_factory=dict)
    trip: str | None = None
    log_path: str | None = None
    safe_command: bool | None = None          # None: no bus frames to tell (simulation)
    safe_command_detail: str = ""
    error: str | None = None
    skipped: str | None = None
    wall_s: float = 0.0
    cpu_s: float = 0.0                        # this process's CPU time for the case (wall_s / cpu_s: how loaded)
    trace: dict[str, list[float]] = field(default_factory=dict)   # downsampled series for the report
    output: str = ""                          # the processes' stderr tails, for the JUnit and the report
    matrix_values: tuple[tuple[str, Any], ...] = ()
    ran_in: str = ""                          # host:pid of the process that ran the case (a Dask worker or us)
    checks: list[Check] = field(default_factory=list)
    verdict: Verdict = Verdict.PASS

    @property
    def failed_checks(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]


# key -> (scale, unit) for messages; others print as they are
_UNITS = {"_m": (1e3, "mm"), "_mps": (1e3, "mm/s"), "_s": (1.0, "s"), "_fraction": (100.0, "%"), "bus_load": (100.0, "%")}


def show(key: str, value: float | None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    for suffix, (scale, unit) in _UNITS.items():
        if key.endswith(suffix):
            if suffix == "_s" and key.startswith(("lateness", "compute")):
                return f"{value * 1e6:.4g} us"
            return f"{value * scale:.4g} {unit}"
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def judge(result: CaseResult, criteria: Criteria, figures_of: Mapping[str, Mapping[str, Any]]) -> CaseResult:
    """Set result.checks and result.verdict; figures_of maps case names to their summaries (ratios)."""
    if result.skipped is not None:
        result.verdict = Verdict.SKIPPED
        return result
    if result.error is not None:
        result.verdict = Verdict.ERROR
        result.checks = [Check("run", False, result.error)]
        return result
    checks = [_trip_check(criteria.trip, result.trip)] if criteria.trip is not None else []
    if criteria.safe_command:
        checks.append(_safe_command_check(result))
    for key, bound in criteria.bounds().items():
        checks.extend(_bound_checks(key, bound, result.summary.get(key), figures_of))
    result.checks = checks
    result.verdict = Verdict.PASS if all(c.passed for c in checks) else Verdict.FAIL
    return result


def _trip_check(expected: str | list[str], trip: str | None) -> Check:
    alternatives = [expected] if isinstance(expected, str) else list(expected)
    wanted = [a.strip().lower() for a in alternatives]
    shown = " or ".join(repr(a) for a in alternatives)
    if wanted == ["none"]:
        return Check("trip", trip is None, "no trip" if trip is None else f"tripped: {trip} (expected no trip)")
    if trip is None:
        return Check("trip", False, f"no trip (expected {'one' if wanted == ['any'] else shown})")
    if wanted == ["any"] or any(w in trip.lower() for w in wanted):
        return Check("trip", True, f"tripped as expected: {trip}")
    return Check("trip", False, f"tripped: {trip} (expected {shown})")


def _safe_command_check(result: CaseResult) -> Check:
    if result.safe_command is None:
        return Check("safe_command", False, result.safe_command_detail or "no bus frames in the log to check")
    return Check("safe_command", result.safe_command, result.safe_command_detail)


def _bound_checks(key: str, bound: Bound, measured: Any, figures_of: Mapping[str, Mapping[str, Any]]) -> list[Check]:
    if not isinstance(measured, (int, float)) or isinstance(measured, bool) or math.isnan(measured):
        return [Check(key, False, f"{key} = {show(key, None)}: not measured in this run")]
    checks = []
    if bound.max is not None:
        checks.append(Check(key, measured <= bound.max, f"{key} = {show(key, measured)}, limit max {show(key, bound.max)}"))
    if bound.min is not None:
        checks.append(Check(key, measured >= bound.min, f"{key} = {show(key, measured)}, limit min {show(key, bound.min)}"))
    if bound.min_ratio is not None or bound.max_ratio is not None:
        assert bound.of is not None  # Bound's validator
        reference = (figures_of.get(bound.of) or {}).get(key)
        if not isinstance(reference, (int, float)) or not math.isfinite(reference):
            return checks + [Check(key, False, f"{key}: case {bound.of!r} has no figure to compare with")]
        for ratio, is_max in ((bound.max_ratio, True), (bound.min_ratio, False)):
            if ratio is None:
                continue
            limit = ratio * reference
            ok = measured <= limit if is_max else measured >= limit
            checks.append(Check(key, ok, f"{key} = {show(key, measured)}, limit {'max' if is_max else 'min'} "
                                         f"{ratio:g} x {bound.of} ({show(key, reference)}) = {show(key, limit)}"))
    return checks
