"""The `rig` command as a user types it: simulate, report, review, errors."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from logs.reader import read_run

ROOT = Path(__file__).resolve().parents[2]
PAPER = str(ROOT / "configs" / "paper.yaml")
SIMULATE_KEYS = {"max_abs_error_m", "rms_error_m", "max_abs_velocity_error_mps", "stuck_time_s",
                 "valve_saturated_fraction", "simulated_s", "wall_s"}


def rig(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout)


@pytest.fixture(scope="module")
def simulated_log(tmp_path_factory) -> tuple[Path, dict]:
    log = tmp_path_factory.mktemp("runs") / "paper.mcap"
    done = rig("simulate", PAPER, "--json", "--log", str(log))
    assert done.returncode == 0, done.stderr
    return log, json.loads(done.stdout)


def test_simulate_json_has_the_promised_keys(simulated_log) -> None:
    _, summary = simulated_log
    assert SIMULATE_KEYS <= summary.keys()
    assert summary["simulated_s"] == pytest.approx(2.0)
    assert summary["max_abs_error_m"] < 6e-3


def test_simulate_table_and_overrides() -> None:
    done = rig("simulate", PAPER, "--no-log", "--set", "controller.name=eq19", "--set", "plant.friction.coulomb_n=20")
    assert done.returncode == 0, done.stderr
    assert "max |position error|" in done.stdout and "real time factor" in done.stdout


@pytest.mark.parametrize(
    ("args", "start"),
    [
        (["--set", "plant.mass_kg=-3"], "rig simulate: plant.mass_kg:"),
        (["--set", "plant.massa=3"], "rig simulate: plant.massa: unknown key"),
        (["--set", "controller.name=eq99"], "rig simulate: controller.name: unknown controller 'eq99'"),
        (["--set", "safety.soft_limits_m=[-0.7,0.5]"], "rig simulate: safety.soft_limits_m:"),
    ],
)
def test_bad_config_is_one_line_and_exit_2(args: list[str], start: str) -> None:
    done = rig("simulate", PAPER, "--no-log", *args)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(start), done.stderr


def test_missing_config_file_is_one_line() -> None:
    done = rig("simulate", "configs/nope.yaml", "--no-log")
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1


def test_bus_without_its_subcommand_is_a_usage_error_on_stderr() -> None:
    done = rig("bus")
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.strip().splitlines()[-1] == "rig bus: error: the following arguments are required: scan|dump|replay"


@pytest.mark.slow
def test_ctrl_c_ends_a_simulation_as_an_e_stop_and_keeps_its_log(tmp_path: Path) -> None:
    # It lost everything: the records were in memory and the log is written at the end.
    log = tmp_path / "long.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "simulate", PAPER, "--json", "--log", str(log),
                             "--set", "trajectory.duration_s=3000", "--set", "trajectory.period_s=6000"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    time.sleep(6.0)                        # imports done, well inside the run (minutes of simulated time)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err
    assert "TRIP: e-stop: SIGINT" in err
    summary = json.loads(out)
    assert 0 < summary["cycles"] < 3_000_001
    run = read_run(log)
    assert run.complete and len(run.cycles["t_s"]) == summary["cycles"]


def test_trip_exits_non_zero_with_the_reason() -> None:
    done = rig("simulate", PAPER, "--no-log", "--set", "controller.name=eq24")
    assert done.returncode == 1
    assert "TRIP: soft limit" in done.stderr


def test_report_from_the_log_matches_the_simulation(simulated_log) -> None:
    log, summary = simulated_log
    done = rig("report", str(log), "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    for key in ("max_abs_error_m", "rms_error_m", "max_abs_velocity_error_mps", "stuck_time_s",
                "valve_saturated_fraction", "simulated_s"):
        assert report[key] == pytest.approx(summary[key], rel=1e-9, abs=1e-12), key


def test_review_saves_a_recording(simulated_log, tmp_path: Path) -> None:
    log, _ = simulated_log
    out = tmp_path / "run.rrd"
    done = rig("review", str(log), "--save", str(out))
    assert done.returncode == 0, done.stderr
    assert out.stat().st_size > 10_000


def test_simulate_log_is_whole_when_the_command_ends_without_teardown(simulated_log) -> None:
    """The console ends `rig simulate` with os._exit once done (no interpreter teardown): the JSON
    it printed is complete and the log it wrote holds every cycle the summary counts."""
    from logs.reader import read_run

    log, summary = simulated_log
    run = read_run(log)
    assert run.complete and run.read_error is None    # closed with its footer
    assert len(run.cycles["cycle"]) == summary["cycles"]


def test_stdout_closed_by_its_reader_ends_quietly(tmp_path: Path) -> None:
    """`rig simulate | head -3`: the reader going away is no internal error, and the log is written."""
    log = tmp_path / "piped.mcap"
    process = subprocess.Popen([sys.executable, "-m", "rig.cli", "simulate", PAPER, "--log", str(log)],
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert process.stdout is not None and process.stderr is not None
    process.stdout.close()
    stderr = process.stderr.read()
    assert process.wait(timeout=120) == 141, stderr
    assert stderr == ""
    from logs.reader import read_run

    assert read_run(log).complete


def test_simulate_in_process_leaves_the_signal_handlers_as_it_found_them() -> None:
    import signal as signals

    from rig.cli import main

    before = {sig: signals.getsignal(sig) for sig in (signals.SIGINT, signals.SIGTERM)}
    assert main(["simulate", PAPER, "--no-log", "--json"]) == 0
    assert {sig: signals.getsignal(sig) for sig in before} == before   # SIG_IGN here reached every later child


def test_run_in_process_asks_for_its_signal_handlers_back(monkeypatch) -> None:
    # rig run's restore_signals=False (ignore SIGINT/SIGTERM at the end) is for the console only: in process
    # (tests call main()) it left both ignored for the rest of the process and everything it started.
    import rig.run
    from rig.cli import main
    from rig.outcome import RunOutcome

    asked = {}

    def fake_run(config, **kwargs):
        asked.update(kwargs)
        return RunOutcome(summary={"cycles": 0}, trip=None, result=None, log_path=None)

    monkeypatch.setattr(rig.run, "run", fake_run)
    assert main(["run", PAPER, "--no-log", "--json"]) == 0
    assert asked["restore_signals"] is True
