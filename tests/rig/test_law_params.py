"""controller.<law>.*: a law's parameters through `rig simulate --set`, and every wrong one a one-line exit 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig import build
from rig.cli import main
from rig.config import load_config

ROOT = Path(__file__).resolve().parents[2]
PAPER = str(ROOT / "configs" / "paper.yaml")


@pytest.mark.parametrize(("setting", "line"), [
    # the old flat spelling: the key names the law it now belongs to
    ("controller.mu=1.2", "controller.mu: unknown key; mu is a parameter of the law eq24: write controller.eq24.mu"),
    # a bound of the law's own dataclass, reported on the key the user wrote (not on controller.name)
    ("controller.eq24.mu=1.2", "controller.eq24.mu: Input should be less than or equal to 1 (got 1.2)"),
    ("controller.eq24.eta=0", "controller.eq24.eta: Input should be greater than or equal to 0.05 (got 0)"),
    ("controller.eq24.mu=high", "controller.eq24.mu: Input should be a valid number"),
    # a parameter of another law
    ("controller.eq24.q=5", "controller.eq24.q: unknown key; q belongs to the laws eq17 and eq20 "
                            "(controller.eq17.q), not to eq24 (whose parameters are mu, eta)"),
    ("controller.eq16.mu=0.8", "controller.eq16.mu: unknown key; mu belongs to the law eq24 (controller.eq24.mu), "
                               "not to eq16 (which has no parameters of its own)"),
    ("controller.pressure_free_5port.mu=0.8", "controller.pressure_free_5port: unknown key; pressure_free_5port is "
                                              "another name of the law eq24: its parameters are controller.eq24.*"),
    ("controller.eq24.muu=0.8", "controller.eq24.muu: unknown key (did you mean controller.eq24.mu?)"),
    ("controller.pid.kp=-1", "controller.pid.kp: Input should be greater than or equal to 0 (got -1)"),
])
def test_a_wrong_law_parameter_is_one_line_exit_2_naming_the_key(setting: str, line: str, capsys) -> None:
    code = main(["simulate", PAPER, "--no-log", "--set", "controller.name=eq24", "--set", setting])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith(f"rig simulate: {line}"), err


@pytest.mark.parametrize(("name", "setting", "attribute", "value"), [
    ("eq24", "controller.eq24.mu=0.8", "mu", 0.8),
    ("eq17", "controller.eq17.pb_set_pa=3e5", "pb_set_pa", 3e5),
    ("eq20", "controller.eq20.q=20", "q", 20.0),
    ("pid", "controller.pid.bandwidth_rad_s=40", "bandwidth_rad_s", 40.0),
])
def test_a_law_parameter_reaches_the_law(name: str, setting: str, attribute: str, value: float) -> None:
    layout = ["plant.valve.layout=two_three_port"] if name in ("eq17", "eq20") else []
    config = load_config(PAPER, [f"controller.name={name}", setting, *layout])
    assert getattr(build.controller(config).params, attribute) == value


def test_parameters_of_a_law_not_chosen_are_checked_and_left_unused() -> None:
    """A config may carry several laws' parameters (switching controller.name with --set keeps working)."""
    config = load_config(PAPER, ["controller.name=eq16", "controller.eq24.mu=0.8"])
    assert config.controller.eq24.mu == 0.8
    assert type(build.controller(config)).__name__ == "FeedbackLinearisation5Port"


def test_simulate_runs_with_a_law_parameter(capsys) -> None:
    code = main(["simulate", PAPER, "--no-log", "--json", "--set", "controller.name=eq24",
                 "--set", "safety.braking_mps2=1000", "--set", "controller.eq24.mu=0.8"])
    assert code == 0, capsys.readouterr().err
