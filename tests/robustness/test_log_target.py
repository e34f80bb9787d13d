"""Where the log goes: logging.enabled honoured by simulate, a widened safety limit is said, the log dir is checked."""

from __future__ import annotations

from pathlib import Path

from logs.disk import estimate_log_bytes
from logs.reader import read_run
from rig.cli import EXIT_OK, main

ROOT = Path(__file__).resolve().parents[2]
PAPER = str(ROOT / "configs" / "paper.yaml")


def test_simulate_honours_logging_enabled_false(tmp_path, capsys) -> None:
    runs = tmp_path / "runs"
    assert main(["simulate", PAPER, "--set", f"logging.directory={runs}", "--set", "logging.enabled=false"]) == EXIT_OK
    assert not runs.exists() or not list(runs.iterdir())
    assert main(["simulate", PAPER, "--set", f"logging.directory={runs}"]) == EXIT_OK
    assert len(list(runs.glob("*.mcap"))) == 1
    explicit = tmp_path / "asked.mcap"          # an explicit --log asks for a log whatever the config says
    assert main(["simulate", PAPER, "--set", "logging.enabled=false", "--log", str(explicit)]) == EXIT_OK
    assert read_run(explicit).n_cycles > 1000
    capsys.readouterr()


def test_logging_name_stays_inside_the_directory(tmp_path, capsys) -> None:
    runs = tmp_path / "runs"
    assert main(["simulate", PAPER, "--set", f"logging.directory={runs}", "--set", "logging.name=plain-name_1"]) == 0
    assert [p.name for p in runs.iterdir()] == ["plain-name_1.mcap"]
    capsys.readouterr()


def test_a_widened_safety_limit_is_said_on_every_run_and_logged(tmp_path, capsys) -> None:
    log = tmp_path / "widened.mcap"
    code = main(["simulate", PAPER, "--log", str(log), "--set", "safety.heartbeat_timeout_s=5",
                 "--set", "safety.widen=[heartbeat_timeout_s]"])
    err = capsys.readouterr().err
    said = "safety.heartbeat_timeout_s = 5.0 is allowed past its ordinary bound by safety.widen"
    assert code == EXIT_OK
    assert f"warning: {said}" in err
    assert [e.message for e in read_run(log).events if e.kind == "safety.widen"] == [said]


def test_the_estimate_is_an_upper_bound_of_a_real_log(tmp_path, capsys) -> None:
    log = tmp_path / "paper.mcap"
    assert main(["simulate", PAPER, "--log", str(log)]) == EXIT_OK
    capsys.readouterr()
    estimate = estimate_log_bytes(2.0, 1e-3, frames_per_cycle=0)
    assert log.stat().st_size < estimate.bytes / 1.5 < 4 * log.stat().st_size   # bound, not a wild guess
