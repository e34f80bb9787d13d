"""Issue #9's figures with modelled sensors (1 um encoder, 200 Pa noise), `rig simulate` at 1 kHz.

The bounds are the issue's; bench/control.py prints the whole comparison table.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from rig.config import ConfigError, load_config
from rig.outcome import records_to_columns
from rig.simulate import simulate

UDP = Path(__file__).resolve().parents[2] / "configs" / "emulator-udp.yaml"
MODELLED = ("simulate.sensors=modelled", "logging.enabled=false")
FS45_FC20 = ("plant.friction.static_n=45", "plant.friction.coulomb_n=20")
OBSERVER = ("controller.friction_compensation=observer",)
MOVE_S = 1.0
MOVE_AND_HOLD = ("trajectory.kind=point_to_point", "trajectory.start_m=-0.5", "trajectory.end_m=-0.2",
                 f"trajectory.duration_s={MOVE_S}", "trajectory.hold_s=1")
TWO_VALVE = ("plant.valve.layout=two_three_port", "controller.name=eq17")
ENCODER_NOISE_MPS = 1e-3      # one count per period


@cache
def run(*overrides: str) -> dict:
    outcome = simulate(load_config(UDP, [*MODELLED, *overrides]))
    c = records_to_columns(outcome.result.records)
    error = c["true_position_m"] - c["theta1_m"]
    settled = c["t_s"] >= MOVE_S + 0.5
    hold = c["t_s"] >= MOVE_S
    moving = c["true_velocity_mps"][hold]
    moving = moving[np.abs(moving) > ENCODER_NOISE_MPS]
    return {
        "trip": outcome.trip, "max": float(np.max(np.abs(error))), "rms": float(np.sqrt(np.mean(error**2))),
        "hold": float(np.max(np.abs(error[settled]))),
        "reversals": int(np.sum(np.diff(np.sign(moving)) != 0)) if moving.size else 0,
    }


def test_cosine_with_static_and_coulomb_friction_within_2_mm_max_and_half_a_mm_rms() -> None:
    result = run(*FS45_FC20, *OBSERVER)
    assert result["trip"] is None
    assert result["max"] <= 2e-3 and result["rms"] <= 0.5e-3
    assert result["max"] < 0.5 * run(*FS45_FC20, "controller.friction_compensation=paper")["max"]


def test_never_hurts_without_friction() -> None:
    off, observer = run(), run(*OBSERVER)
    assert observer["trip"] is None
    assert observer["max"] <= off["max"] + 0.2e-3


@pytest.mark.parametrize("extra", [(), ("emulator.plant.mass_kg=12",), TWO_VALVE],
                         ids=["model", "true_mass_12", "two_valve_eq17"])
def test_move_and_hold_settles_within_a_tenth_of_a_mm_and_does_not_hunt(extra: tuple[str, ...]) -> None:
    result = run(*MOVE_AND_HOLD, *FS45_FC20, *OBSERVER, *extra)
    assert result["trip"] is None
    assert result["hold"] <= 0.1e-3
    assert result["reversals"] == 0


@pytest.mark.parametrize("extra", [(), ("emulator.plant.mass_kg=12",), ("plant.valve.layout=two_three_port",)],
                         ids=["model", "true_mass_12", "two_valve"])
def test_pid_move_and_hold_without_friction(extra: tuple[str, ...]) -> None:
    result = run(*MOVE_AND_HOLD, "controller.name=pid", *extra)
    assert result["trip"] is None
    assert result["hold"] <= 0.1e-3


@pytest.mark.parametrize("compensation", ["paper", "observer"])
def test_pid_wrapped_by_a_compensation_does_not_trip(compensation: str) -> None:
    result = run(*MOVE_AND_HOLD, *FS45_FC20, "controller.name=pid", f"controller.friction_compensation={compensation}")
    assert result["trip"] is None


UNKNOWN_FRICTION = ("emulator.plant.friction.static_n=45", "emulator.plant.friction.coulomb_n=20")


@pytest.mark.parametrize("case", [
    UNKNOWN_FRICTION,                                        # the controller's model has none
    (*FS45_FC20, "emulator.plant.mass_kg=12"),
    (*FS45_FC20, "plant.valve.layout=two_three_port", "controller.name=eq20"),
    (*FS45_FC20, "controller.name=eq19"),
], ids=["unknown_friction", "true_mass_12", "eq20", "eq19"])
def test_other_plants_and_laws_do_not_trip(case: tuple[str, ...]) -> None:
    cosine, hold = run(*case, *OBSERVER), run(*MOVE_AND_HOLD, *case, *OBSERVER)
    assert cosine["trip"] is None and hold["trip"] is None
    assert cosine["max"] < 6e-3


def test_the_compensation_setting_takes_false_paper_true_and_observer_only() -> None:
    assert load_config(UDP, ["controller.friction_compensation=true"]).controller.friction_compensation == "paper"
    assert load_config(UDP, ["controller.friction_compensation=false"]).controller.friction_compensation is False
    with pytest.raises(ConfigError, match="controller.friction_compensation"):
        load_config(UDP, ["controller.friction_compensation=kalman"])


def test_eq24_with_the_observer_is_a_config_error_not_a_trip() -> None:
    from rig import build

    config = load_config(UDP, ["controller.name=eq24", *OBSERVER])
    with pytest.raises(ConfigError, match="pressures"):
        build.controller(config)
