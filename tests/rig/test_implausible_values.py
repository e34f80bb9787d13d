"""Values a schema's types allow but no cylinder has: refused in one line naming the key (exit 2), never a
run that means nothing (an estimate frozen, a compensation switched off by a zero, a 300-digit stop)."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig.cli import main

PAPER = str(Path(__file__).resolve().parents[2] / "configs" / "paper.yaml")


@pytest.mark.parametrize(("setting", "line"), [
    ("safety.braking_mps2=1e-300", "safety.braking_mps2: Input should be greater than or equal to 0.01"),
    ("controller.kappa=0", "controller.kappa: Input should be greater than 0"),
    ("controller.eq24.mu=1e-300", "controller.eq24.mu: Input should be greater than or equal to 0.05"),
    ("controller.observer.hold_window_m=1e300", "controller.observer.hold_window_m: Input should be less than or "
                                                "equal to 0.01"),
    ("estimator.bandwidth_rad_s=1e-300", "estimator.bandwidth_rad_s: 1e-300 rad/s is slower than the fastest "
                                         "controller pole (15 rad/s)"),
    ("controller.observer.bandwidth_rad_s=3", "controller.observer.bandwidth_rad_s: 3 rad/s is slower than the "
                                              "fastest controller pole (15 rad/s)"),
])
def test_an_implausible_value_is_one_line_exit_2(setting: str, line: str, capsys) -> None:
    code = main(["simulate", PAPER, "--no-log", "--set", "controller.friction_compensation=observer",
                 "--set", setting])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith(f"rig simulate: {line}"), err


def test_a_stop_far_off_the_stroke_is_said_in_four_digits(capsys) -> None:
    from rig.safety import _metres

    assert _metres(0.50049) == "+0.5005" and _metres(2.9e301) == "+2.9e+301"
