"""Verdicts that do not depend on the machine's speed (issue #21): one plan, N runs idle, N with CPU hogs.

    python -m bench.verdicts [--runs N] [--hogs H] [--plan plans/faults.yaml] [--only GLOB] [--out DIR]

Runs `rig test PLAN --target emulator` (the command a user runs, as a child process) N times on the
machine as it is, then N times with H CPU hogs beside it (`yes > /dev/null` each, started here and
killed by PID), and prints a table case x run -> verdict and how many runs gave the same verdict set
as the first. Each run's load average is printed with it: a shared machine is never truly idle.
Needs root for the emulator cases' private network namespaces (udp_multicast), as rig test does.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PLANS = ROOT / "plans"
RUN_TIMEOUT_S = 1800.0   # a guard against a hung run, far above a plan's minutes


@dataclass(frozen=True)
class PlanRun:
    """One `rig test` of the plan: each case's verdict (PASS, FAIL, ERROR, SKIPPED) and why it failed."""

    label: str                      # idle-3, hogs-1, ...
    hogs: int
    verdicts: dict[str, str]
    why: dict[str, str] = field(default_factory=dict)   # case -> failure or error message
    exit_code: int = 0
    wall_s: float = 0.0
    load_before: float = 0.0        # 1-minute load average when the run started
    load_after: float = 0.0

    @property
    def verdict_set(self) -> tuple[tuple[str, str], ...]:
        return tuple(sorted(self.verdicts.items()))


def verdicts_from_junit(path: Path) -> tuple[dict[str, str], dict[str, str]]:
    """Case name -> verdict, and case name -> the failure's or error's message, from rig test's JUnit."""
    verdicts, why = {}, {}
    for case in ET.parse(path).getroot().iter("testcase"):
        name = case.get("name", "?")
        verdict = "PASS"
        for tag in ("failure", "error", "skipped"):
            child = case.find(tag)
            if child is not None:
                verdict = {"failure": "FAIL", "error": "ERROR", "skipped": "SKIPPED"}[tag]
                why[name] = child.get("message", "")
                break
        verdicts[name] = verdict
    return verdicts, why


@contextmanager
def cpu_hogs(count: int) -> Iterator[list[int]]:
    """`yes > /dev/null`, count times, for the duration of the block; every one killed by its PID after."""
    hogs: list[subprocess.Popen] = []
    try:
        for _ in range(count):
            hogs.append(subprocess.Popen(["yes"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        yield [hog.pid for hog in hogs]
    finally:
        for hog in hogs:
            hog.kill()
        for hog in hogs:
            hog.wait(timeout=10)


def run_plan(plan: Path, out_dir: Path, label: str, hogs: int, extra: Sequence[str] = ()) -> PlanRun:
    """`rig test PLAN --target emulator` once (with `hogs` CPU hogs beside it); its verdicts from the JUnit."""
    out = out_dir / label
    junit = out / "junit.xml"
    argv = [sys.executable, "-m", "rig.cli", "test", str(plan), "--target", "emulator",
            "--out", str(out), "--junit", str(junit), *extra]
    load_before = os.getloadavg()[0]
    started = time.perf_counter()
    with cpu_hogs(hogs):
        done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    wall = time.perf_counter() - started
    (out / "rig-test.out").parent.mkdir(parents=True, exist_ok=True)
    (out / "rig-test.out").write_text(done.stdout + done.stderr)
    if not junit.exists():
        return PlanRun(label, hogs, {"(rig test)": f"ERROR exit {done.returncode}"},
                       {"(rig test)": (done.stderr or done.stdout).strip()[-300:]}, done.returncode, wall,
                       load_before, os.getloadavg()[0])
    verdicts, why = verdicts_from_junit(junit)
    return PlanRun(label, hogs, verdicts, why, done.returncode, wall, load_before, os.getloadavg()[0])


def identical_to_first(runs: Sequence[PlanRun]) -> int:
    """How many runs gave exactly the first run's verdict set (the first included)."""
    return sum(run.verdict_set == runs[0].verdict_set for run in runs) if runs else 0


def verdict_table(runs: Sequence[PlanRun]) -> str:
    """Case x run -> verdict (P, F, E, S), each run's load and wall time under it, and the summary line."""
    cases = list(dict.fromkeys(name for run in runs for name in run.verdicts))
    short = {"PASS": "P", "FAIL": "F", "ERROR": "E", "SKIPPED": "S"}
    width = max([len("case")] + [len(c) for c in cases])
    cell = max(len(run.label) for run in runs) if runs else 4
    lines = ["case".ljust(width) + "  " + " ".join(run.label.rjust(cell) for run in runs)]
    lines.append("-" * len(lines[0]))
    for case in cases:
        marks = [short.get(run.verdicts.get(case, "-"), run.verdicts.get(case, "-")[:1]) for run in runs]
        lines.append(case.ljust(width) + "  " + " ".join(m.rjust(cell) for m in marks))
    lines.append("-" * len(lines[0]))
    lines.append("load 1m".ljust(width) + "  " + " ".join(f"{run.load_before:.1f}".rjust(cell) for run in runs))
    lines.append("wall s".ljust(width) + "  " + " ".join(f"{run.wall_s:.0f}".rjust(cell) for run in runs))
    same = identical_to_first(runs)
    lines.append(f"{same} of {len(runs)} identical (verdict sets equal to {runs[0].label}'s)" if runs else "no runs")
    for run in runs:
        if run.verdict_set != runs[0].verdict_set:
            differ = {c: v for c, v in run.verdicts.items() if runs[0].verdicts.get(c) != v}
            lines.append(f"  {run.label} differs: " + "; ".join(f"{c} {v} ({run.why.get(c, '')[:120]})"
                                                                for c, v in differ.items()))
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.verdicts", description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="runs idle, and as many again with the hogs (default 20)")
    parser.add_argument("--hogs", type=int, default=2, help="CPU hogs (`yes > /dev/null`) in the loaded runs (default 2)")
    parser.add_argument("--plan", default=str(PLANS / "faults.yaml"))
    parser.add_argument("--out", default=None, help="per-run outputs (default runs/bench-verdicts-DATE)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="passed on to rig test")
    parser.add_argument("--only", action="append", default=[], metavar="GLOB", help="passed on to rig test: these cases")
    args = parser.parse_args(argv)
    if args.runs < 1 or args.hogs < 0:
        parser.error("--runs must be >= 1 and --hogs >= 0")
    out = Path(args.out or ROOT / "runs" / f"bench-verdicts-{time.strftime('%Y%m%d-%H%M%S')}")
    extra = [item for key_value in args.set for item in ("--set", key_value)]
    extra += [item for glob in args.only for item in ("--only", glob)]
    runs: list[PlanRun] = []
    for hogs, name in ((0, "idle"), (args.hogs, "hogs")):
        for i in range(1, args.runs + 1):
            run = run_plan(Path(args.plan), out, f"{name}-{i}", hogs, extra)
            runs.append(run)
            print(f"{run.label}: exit {run.exit_code}, {run.wall_s:.0f} s, load {run.load_before:.1f} -> "
                  f"{run.load_after:.1f}, " + " ".join(f"{c}={v}" for c, v in run.verdicts.items()), flush=True)
    print()
    print(f"rig test {args.plan} --target emulator: {args.runs} runs as the machine is, {args.runs} with "
          f"{args.hogs} CPU hog(s); {os.cpu_count()} CPUs")
    print(verdict_table(runs))
    return 0 if identical_to_first(runs) == len(runs) else 1


if __name__ == "__main__":
    raise SystemExit(main())
