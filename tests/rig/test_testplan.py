"""Test plans: schema, matrix expansion, criteria, and `rig test` / `rig sweep` on the simulation."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from rig.cli import main
from rig.config import ConfigError
from rig.testplan.plan import Criteria, expand, load_plan, validate_plan
from rig.testplan.verdict import CaseResult, Verdict, judge

ROOT = Path(__file__).resolve().parents[2]
PLANS = ROOT / "plans"
PAPER_CONFIG = str(ROOT / "configs" / "paper.yaml")


def plan(**scenario) -> dict:
    return {"name": "t", "config": PAPER_CONFIG, "scenarios": [{"name": "s", **scenario}]}


# ----------------------------------------------------------------------------- schema


@pytest.mark.parametrize("data, message", [
    ({"name": "t", "config": "c.yaml", "scenarios": [{"name": "a", "sett": {}}]}, "scenarios[a].sett: unknown key"),
    (plan(criteria={"max_error_m": {"max": 1}}), "not a figure a run reports (did you mean max_abs_error_m?)"),
    (plan(criteria={"max_abs_error_m": {"max_ratio": 0.5}}), "need the case they refer to"),
    (plan(criteria={"max_abs_error_m": {}}), "give at least one of"),
    (plan(faults={"stuck_encoder": 1}), "stuck_encoder"),
    (plan(matrix={"plant.mass_kg": []}), "give at least one value"),
    ({"name": "t", "config": "c.yaml", "scenarios": [{"name": "a"}, {"name": "a"}]}, "names must be unique (a twice)"),
    ({"name": "t", "scenarios": [{"name": "a"}]}, "config: missing"),
    (plan(name="a b"), "use letters, digits"),
    (plan(criteria={"max_abs_error_m": {"max_ratio": 0.5, "of": "eq61"}}),
     "scenarios[s].criteria.max_abs_error_m.of: no case named 'eq61' in this plan (cases: s)"),
    (plan(matrix={"plant.mass_kg": [5.0, 10.0]}, criteria={"rms_error_m": {"max_ratio": 2, "of": "s[mass_kg=7]"}}),
     "no case named 's[mass_kg=7]' in this plan (did you mean s[mass_kg=5]?)"),
])
def test_a_wrong_plan_is_one_line_naming_the_key(data: dict, message: str) -> None:
    with pytest.raises(ConfigError) as error:
        validate_plan(data, source="p.yaml")
    assert message in str(error.value) and "\n" not in str(error.value)
    assert str(error.value).startswith("p.yaml: ")


def test_a_ratio_may_refer_to_a_matrix_case() -> None:
    validate_plan(plan(matrix={"plant.mass_kg": [5.0, 10.0]}, criteria={"rms_error_m": {"max_ratio": 2, "of": "s[mass_kg=5]"}}))


def test_a_matrix_is_one_case_per_combination_named_by_its_values() -> None:
    p = validate_plan(plan(set={"controller.name": "eq19"},
                           matrix={"plant.mass_kg": [8.0, 12.0], "plant.friction.static_n": [0, 30, 45]}))
    cases = expand(p, ROOT / "plans" / "x.yaml", ["loop.period_s=0.002"])
    assert [c.name for c in cases][:3] == ["s[mass_kg=8,static_n=0]", "s[mass_kg=8,static_n=30]",
                                           "s[mass_kg=8,static_n=45]"]
    assert len(cases) == 6 and len({c.name for c in cases}) == 6
    last = cases[-1]
    assert last.overrides == ('controller.name="eq19"', "plant.mass_kg=12.0", "plant.friction.static_n=45",
                              "loop.period_s=0.002")   # the command line's --set comes last: it wins
    assert dict(last.matrix_values) == {"plant.mass_kg": 12.0, "plant.friction.static_n": 45}


def test_config_paths_are_relative_to_the_plan() -> None:
    p = load_plan(PLANS / "paper.yaml")
    assert Path(expand(p, PLANS / "paper.yaml")[0].config_path).resolve() == ROOT / "configs" / "paper.yaml"


@pytest.mark.parametrize("name", ["paper", "faults", "robustness"])
def test_shipped_plans_validate_and_their_configs_load(name: str) -> None:
    from rig.testplan.targets import case_config

    p = load_plan(PLANS / f"{name}.yaml")
    cases = expand(p, PLANS / f"{name}.yaml")
    for case in cases:
        case_config(case, "sim")
        case_config(case, "emulator")
    assert len(cases) == {"paper": 10, "faults": 13, "robustness": 60}[name]


def test_lockstep_cases_keep_the_configs_heartbeat_times() -> None:
    # Lockstep's watchdogs count loop periods (model time), so nothing needs widening for a slow machine:
    # the heartbeat times a case runs with are the config's, in lockstep and in real time alike.
    from rig.config import load_config
    from rig.testplan.targets import case_config

    p = load_plan(PLANS / "paper.yaml")
    case = expand(p, PLANS / "paper.yaml")[0]
    config, base = case_config(case, "emulator"), load_config(case.config_path)
    assert config.loop.lockstep and not config.loop.realtime.enabled
    for section, key in (("safety", "heartbeat_timeout_s"), ("emulator", "heartbeat_timeout_s"),
                         ("devices", "consumer_heartbeat_s")):
        assert getattr(getattr(config, section), key) == getattr(getattr(base, section), key)
    assert "heartbeat_timeout_s" not in config.safety.widen


def test_the_faults_plan_covers_every_fault_the_emulator_injects() -> None:
    from plant_emulator.faults import FaultParams

    injected = {key for s in load_plan(PLANS / "faults.yaml").scenarios for key in s.faults} - {"seed"}
    assert injected == set(FaultParams.__dataclass_fields__) - {"seed"}


# ----------------------------------------------------------------------------- criteria


def result(**summary) -> CaseResult:
    return CaseResult(name="c", scenario="c", index=0, target="sim", summary=summary, trip=summary.pop("trip", None))


def test_bounds_pass_and_fail_with_measured_and_limit_in_the_message() -> None:
    criteria = Criteria.model_validate({"max_abs_error_m": {"max": 6e-3}, "stuck_time_s": {"min": 0.05}})
    ok = judge(result(max_abs_error_m=1.5e-3, stuck_time_s=0.1), criteria, {})
    assert ok.verdict == Verdict.PASS and len(ok.checks) == 2
    bad = judge(result(max_abs_error_m=7e-3, stuck_time_s=0.1), criteria, {})
    assert bad.verdict == Verdict.FAIL
    assert [c.describe() for c in bad.failed_checks] == ["max_abs_error_m = 7 mm, limit max 6 mm"]
    missing = judge(result(stuck_time_s=0.1), criteria, {})
    assert missing.verdict == Verdict.FAIL and "not measured" in missing.failed_checks[0].message


def test_ratio_bounds_compare_with_the_named_case() -> None:
    criteria = Criteria.model_validate({"max_abs_error_m": {"max_ratio": 0.5, "of": "base"}})
    assert judge(result(max_abs_error_m=4e-3), criteria, {"base": {"max_abs_error_m": 10e-3}}).verdict == Verdict.PASS
    failed = judge(result(max_abs_error_m=6e-3), criteria, {"base": {"max_abs_error_m": 10e-3}})
    assert failed.verdict == Verdict.FAIL and "0.5 x base (10 mm) = 5 mm" in failed.failed_checks[0].message
    assert judge(result(max_abs_error_m=1e-3), criteria, {}).verdict == Verdict.FAIL   # no reference: no pass


@pytest.mark.parametrize("expected, trip, passed", [
    ("none", None, True), ("none", "following error +51 mm", False),
    ("any", "x", True), ("any", None, False),
    ("Following Error", "following error +51 mm exceeds ...", True), ("heartbeat", "following error", False),
    (["sensors not fresh", "sensor stale"], "sensor stale: no fresh encoder frame", True),
    (["sensors not fresh", "sensor stale"], "heartbeat late", False),
])
def test_trip_criteria(expected: str | list[str], trip: str | None, passed: bool) -> None:
    verdict = judge(result(trip=trip), Criteria.model_validate({"trip": expected}), {}).verdict
    assert (verdict == Verdict.PASS) is passed


def test_safe_command_criterion_needs_bus_frames() -> None:
    criteria = Criteria.model_validate({"safe_command": True})
    sim = result()
    sim.safe_command_detail = "no CAN frames in this log"
    assert judge(sim, criteria, {}).verdict == Verdict.FAIL
    bus = result()
    bus.safe_command, bus.safe_command_detail = True, "valve A: control word 0x00 setpoint 0 (safe)"
    assert judge(bus, criteria, {}).verdict == Verdict.PASS


# ----------------------------------------------------------------------------- rig test, sim


@pytest.mark.slow   # ~15 s: ten runs and eight plots
def test_paper_plan_passes_in_simulation_with_junit_and_report(tmp_path: Path, capsys) -> None:
    from junitparser import JUnitXml

    junit, report = tmp_path / "paper.xml", tmp_path / "report"
    code = main(["test", str(PLANS / "paper.yaml"), "--out", str(tmp_path / "runs"), "--junit", str(junit),
                 "--report", str(report)])
    out = capsys.readouterr().out
    assert code == 0, out
    xml = JUnitXml.fromfile(str(junit))
    cases = [case for suite in xml for case in suite]
    assert len(cases) == 10 and xml.tests == 10
    assert xml.failures == 0 and xml.errors == 0 and xml.skipped == 2      # the two encoder-only rows
    assert sum(1 for c in cases if c.is_passed) == 8
    assert "8 passed, 0 failed, 0 errors, 2 skipped" in out
    index = (report / "index.html").read_text()
    assert index.count("<img src='plots/") == 8
    for case in cases:
        if case.is_passed:
            log = next(line.removeprefix("log: ") for line in case.system_out.splitlines() if line.startswith("log: "))
            assert Path(log).exists() and Path(log).stat().st_size > 0


def test_a_broken_gain_fails_naming_the_criterion_in_junit_and_table(tmp_path: Path, capsys) -> None:
    from junitparser import Failure, JUnitXml

    junit = tmp_path / "broken.xml"
    code = main(["test", str(PLANS / "paper.yaml"), "--set", "controller.poles=[-2,-2,-2]", "--only", "eq1[69]",
                 "--out", str(tmp_path / "runs"), "--junit", str(junit)])
    out = capsys.readouterr().out
    assert code == 1
    xml = JUnitXml.fromfile(str(junit))
    cases = [case for suite in xml for case in suite]
    assert xml.tests == 2 and xml.failures == 2
    for case in cases:
        failure = next(r for r in case.result if isinstance(r, Failure))
        assert "max_abs_error_m = " in failure.message and "limit max 6 mm" in failure.message
        assert "following error" in failure.message               # the trip it made instead of tracking
    rows = [line for line in out.splitlines() if line.startswith(("eq16 ", "eq19 "))]
    assert len(rows) == 2 and all(" FAIL " in r and "max_abs_error_m" in r and "limit max 6 mm" in r for r in rows)


def test_faults_in_simulation_are_skipped_and_that_is_no_test(tmp_path: Path, capsys) -> None:
    plan = PLANS / "faults.yaml"
    code = main(["test", str(plan), "--out", str(tmp_path)])
    captured = capsys.readouterr()
    assert code == 1
    every = len(expand(load_plan(plan), plan))
    assert f"{every} cases: 0 passed, 0 failed, 0 errors, {every} skipped" in captured.out
    assert "no case ran" in captured.err


def test_user_errors_are_one_line_exit_2(tmp_path: Path, capsys) -> None:
    assert main(["test", str(PLANS / "paper.yaml"), "--only", "nothing*", "--out", str(tmp_path)]) == 2
    assert "matches no case" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nconfig: c.yaml\nscenarios: [{name: a, criteria: {trip: none, rms_m: {max: 1}}}]\n")
    assert main(["test", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "rms_m: not a figure" in err and len(err.strip().splitlines()) == 1


def test_a_case_that_cannot_run_is_an_error_not_a_crash(tmp_path: Path, capsys) -> None:
    p = tmp_path / "p.yaml"
    p.write_text(f"name: x\nconfig: {PAPER_CONFIG}\nscenarios:\n"
                 "  - {name: ok, duration_s: 2.0}\n  - {name: short, duration_s: 1.0}\n"
                 "  - {name: wrong, set: {plant.mass: 3}}\n")
    junit = tmp_path / "x.xml"
    assert main(["test", str(p), "--out", str(tmp_path / "runs"), "--junit", str(junit)]) == 1
    out = capsys.readouterr().out
    assert "1 passed, 0 failed, 2 errors" in out
    assert "shorter than the trajectory" in out and "plant.mass: unknown key" in out


def test_sweep_reads_exponent_numbers_as_numbers(tmp_path: Path, capsys) -> None:
    # YAML 1.1 reads 1e-5 as text: mixed with the 0 it made the plot's sort an internal error after every run.
    table = tmp_path / "s.csv"
    code = main(["sweep", PAPER_CONFIG, "--matrix", "plant.valve.dead_band_m=0,1e-5", "--y", "none",
                 "--table", str(table), "--plot", str(tmp_path / "s.png"), "--out", str(tmp_path / "runs")])
    assert code == 0, capsys.readouterr()
    assert [float(r["plant.valve.dead_band_m"]) for r in csv.DictReader(table.open())] == [0.0, 1e-5]


def test_a_plan_reads_exponent_numbers_and_refuses_a_key_twice(tmp_path: Path) -> None:
    p = tmp_path / "p.yaml"
    p.write_text(f"name: t\nconfig: {PAPER_CONFIG}\nscenarios:\n  - name: s\n    matrix: {{plant.valve.dead_band_m: [0, 1e-5]}}\n")
    assert [v for _, v in expand(load_plan(p), p)[1].matrix_values] == [1e-5]
    p.write_text(f"name: t\nname: u\nconfig: {PAPER_CONFIG}\nscenarios:\n  - name: s\n")
    with pytest.raises(ConfigError, match="duplicate key 'name'"):
        load_plan(p)


@pytest.mark.parametrize("args, message", [
    (["--figure", "nope"], "--figure: nope is not a figure"),
    (["--x", "plant.bore_m"], "--x/--y: plant.bore_m is not a matrix key"),
    (["--matrix", "plant.bore_m=[1,"], "--matrix 'plant.bore_m=[1,': a value is not valid YAML"),
])
def test_sweep_refuses_a_wrong_axis_before_it_runs_anything(tmp_path: Path, capsys, args: list[str], message: str) -> None:
    code = main(["sweep", PAPER_CONFIG, "--matrix", "plant.mass_kg=8,12", *args, "--out", str(tmp_path / "runs")])
    captured = capsys.readouterr()
    assert code == 2 and message in captured.err
    assert not (tmp_path / "runs").exists() and "passed" not in captured.out


def test_sweep_of_a_config_writes_a_table_and_a_heatmap(tmp_path: Path, capsys) -> None:
    table, plot = tmp_path / "s.csv", tmp_path / "s.png"
    code = main(["sweep", PAPER_CONFIG, "--matrix", "emulator.plant.mass_kg=8,12", "--matrix",
                 "emulator.plant.friction.static_n=0,45", "--figure", "rms_error_m", "--table", str(table),
                 "--plot", str(plot), "--out", str(tmp_path / "runs")])
    assert code == 0, capsys.readouterr()
    rows = list(csv.DictReader(table.open()))
    assert [(r["emulator.plant.mass_kg"], r["emulator.plant.friction.static_n"]) for r in rows] == [
        ("8", "0"), ("8", "45"), ("12", "0"), ("12", "45")]
    errors = {(r["emulator.plant.mass_kg"], r["emulator.plant.friction.static_n"]): float(r["rms_error_m"]) for r in rows}
    assert errors[("12", "45")] > errors[("12", "0")]          # friction the controller does not know costs
    assert plot.stat().st_size > 10_000 and plot.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("name", ["frames_lost_while_moving", "latency_stale_while_moving"])
def test_either_protection_passes_the_cases_that_allow_both(name: str) -> None:
    """Staleness or the valve's own RPDO deadline, whichever the machine makes first: both as the rig says them
    (the EMCY's wording is tests/rig/test_can_io.py's)."""
    from rig.testplan.verdict import _trip_check

    plan = PLANS / "faults.yaml"
    case = next(c for c in expand(load_plan(plan), plan) if c.name == name)
    for trip in ("sensor stale: no fresh encoder frame for 10 cycles",
                 "EMCY from valve_a (node 0x30): error code 0x8250"):
        assert _trip_check(case.criteria.trip, trip).passed, (name, trip)
    assert not _trip_check(case.criteria.trip, "EMCY from valve_a (node 0x30): error code 0x8130").passed
