"""`rig test` end to end: the shipped plans against `rig emulate` (private namespaces), and Dask.

The emulator target starts its own processes per case, each case in a network namespace of
its own; the Dask test starts a real `dask scheduler` and two `dask worker` processes on
127.0.0.1 and runs a matrix there, which must give the serial run's figures.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rig.netns import unavailable_reason
from rig.testplan.engine import Parallelism, run_cases
from rig.testplan.plan import TIMING_FIGURES, expand, load_plan
from rig.testplan.targets import RunOptions
from tests.system.rig_processes import ROOT, timing_stall
from tests.system.test_rig_run_system import last_valve_command

pytestmark = [pytest.mark.system, pytest.mark.slow]
PLANS = ROOT / "plans"


def rig_test(*args: str, timeout_s: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig.cli", "test", *args], capture_output=True, text=True,
                          timeout=timeout_s, cwd=ROOT)


def junit_cases(path: Path):
    from junitparser import JUnitXml

    xml = JUnitXml.fromfile(str(path))
    return xml, [case for suite in xml for case in suite]


def logged(case) -> Path:
    return Path(next(line.removeprefix("log: ") for line in case.system_out.splitlines() if line.startswith("log: ")))


needs_netns = pytest.mark.skipif(unavailable_reason() is not None, reason=str(unavailable_reason()))


@pytest.mark.netns
@needs_netns
def test_paper_plan_passes_against_the_emulator(tmp_path: Path) -> None:
    """The whole plan, two cases at a time in namespaces of their own (over vcan0 .ci/run runs one case per
    control law: there the transport is what is tested, and each case costs the guest a minute)."""
    plan = load_plan(PLANS / "paper.yaml")
    sim_only = [scenario.name for scenario in plan.scenarios if "emulator" not in scenario.targets]
    assert sim_only, "the plan's sim-only rows (measured acceleration) are what this test expects to be skipped"
    junit = tmp_path / "paper.xml"
    done = rig_test(str(PLANS / "paper.yaml"), "--target", "emulator", "--workers", "2", "--junit", str(junit),
                    "--out", str(tmp_path / "runs"))
    assert done.returncode == 0, done.stdout + done.stderr
    xml, cases = junit_cases(junit)
    assert (xml.tests, xml.failures, xml.errors) == (len(plan.scenarios), 0, 0), done.stdout
    assert sorted(case.name for case in cases if case.is_skipped) == sorted(sim_only)
    for case in cases:
        if case.is_passed:
            assert logged(case).stat().st_size > 0


@pytest.mark.netns
@pytest.mark.realtime     # the plan's real-time cases (frames lost and late while moving)
@needs_netns
def test_every_injected_fault_trips_as_expected_and_leaves_the_valve_safe(tmp_path: Path) -> None:
    from logs.reader import read_run

    plan = load_plan(PLANS / "faults.yaml")
    done, xml, cases = run_faults(tmp_path / "all")
    assert xml.tests == len(plan.scenarios) and xml.errors == 0 and xml.skipped == 0, done.stdout + done.stderr
    failed = [case for case in cases if not case.is_passed]
    if failed:
        # A real-time case whose own loop stalled (the machine held it) is run once more; a case that
        # failed on time, or a lockstep one, fails the test.
        stalls = stalled_real_time(failed, plan)
        assert stalls is not None, done.stdout + done.stderr
        again, _, repeated = run_faults(tmp_path / "again", *(arg for c in failed for arg in ("--only", c.name)))
        if any(not case.is_passed for case in repeated):
            still = stalled_real_time([c for c in repeated if not c.is_passed], plan)
            assert still is not None, again.stdout + again.stderr
            pytest.skip(f"the machine could not give real time while it ran: {'; '.join(stalls + still)}")
        cases = [*(c for c in cases if c.is_passed), *repeated]
    else:
        assert done.returncode == 0, done.stdout + done.stderr
    assert "Traceback" not in done.stderr
    expected = {s.name: [s.criteria["trip"]] if isinstance(s.criteria["trip"], str) else s.criteria["trip"]
                for s in plan.scenarios}
    for case in cases:
        log = logged(case)
        control, setpoint = last_valve_command(log)          # decoded here, apart from rig test's own check
        assert control & 1 == 0 and setpoint == 0.0, case.name
        run = read_run(log)
        assert run.complete
        trips = [e.message for e in run.events if e.kind.startswith("trip")]
        if expected[case.name] == ["none"]:                   # a ride-through case: no trip in its log either
            assert trips == [], (case.name, trips)
        else:
            assert trips and any(e.lower() in trips[-1].lower() for e in expected[case.name]), (case.name, trips)
        emulator_out = (log.parent / "emulator.out").read_text()
        assert "emulator stopped" in emulator_out and "Traceback" not in emulator_out


def run_faults(out: Path, *only: str):
    junit = out / "faults.xml"
    done = rig_test(str(PLANS / "faults.yaml"), "--target", "emulator", "--workers", "2", "--junit", str(junit),
                    "--out", str(out / "runs"), *only)
    xml, cases = junit_cases(junit)
    return done, xml, cases


def stalled_real_time(failed, plan) -> list[str] | None:
    """Why each failed case was the machine's (a real-time case whose loop stalled), or None if one was not."""
    realtime = {s.name for s in plan.scenarios if s.realtime}
    reasons = []
    for case in failed:
        # Slots skipped by the loop only: these cases lose or delay frames on purpose, so old frames prove nothing.
        stall = timing_stall(logged(case), max_age_s=math.inf) if case.name in realtime else None
        if stall is None:
            return None
        reasons.append(f"{case.name}: {stall}")
    return reasons


def figures(results) -> list[tuple]:
    return [(r.name, r.trip, r.verdict.value, sorted((k, v) for k, v in r.summary.items()
                                                     if k not in TIMING_FIGURES + ("log",))) for r in results]


def test_a_matrix_on_a_dask_scheduler_with_two_workers_matches_the_serial_run(tmp_path: Path) -> None:
    plan = load_plan(PLANS / "robustness.yaml")
    cases = expand(plan, PLANS / "robustness.yaml")[::6]     # 10 cases across the matrix
    scheduler_file = tmp_path / "scheduler.json"
    dask = str(Path(sys.executable).with_name("dask"))
    processes = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                   "--scheduler-file", str(scheduler_file)], cwd=tmp_path,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for name in ("w1", "w2"):
            processes.append(subprocess.Popen(
                [dask, "worker", address, "--nthreads", "1", "--nworkers", "1", "--no-dashboard", "--host",
                 "127.0.0.1", "--name", name], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                env={**os.environ, "PYTHONPATH": str(ROOT)}))
        _wait_for_workers(address, 2)
        on_cluster = run_cases(cases, RunOptions("sim", str(tmp_path / "cluster")), Parallelism(scheduler=address))
    finally:
        for process in reversed(processes):
            process.terminate()
        for process in processes:
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
    serial = run_cases(cases, RunOptions("sim", str(tmp_path / "serial")))
    assert figures(on_cluster) == figures(serial)
    assert all(r.error is None for r in on_cluster)
    ran_in = {r.ran_in for r in on_cluster}
    assert len(ran_in) == 2 and f":{os.getpid()}" not in "".join(ran_in)   # both workers, not this process


def _wait_for_workers(address: str, n: int, timeout_s: float = 120) -> None:
    from distributed import Client

    with Client(address, timeout="30s") as client:
        client.wait_for_workers(n, timeout=timeout_s)


def test_local_cluster_gives_the_serial_figures(tmp_path: Path) -> None:
    plan = load_plan(PLANS / "paper.yaml")
    cases = expand(plan, PLANS / "paper.yaml")
    parallel = run_cases(cases, RunOptions("sim", str(tmp_path / "p")), Parallelism(workers=2))
    serial = run_cases(cases, RunOptions("sim", str(tmp_path / "s")))
    assert figures(parallel) == figures(serial)
    assert len({r.ran_in for r in parallel if r.skipped is None}) == 2
