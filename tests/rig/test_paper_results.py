"""READING.md's results table, reproduced by `rig simulate` at a 1 ms loop period.

Bounds are the paper's own; the reference simulation's figures are in the
comments for orientation (not asserted: they are another implementation's output).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import pytest

from rig.config import load_config
from rig.simulate import simulate

PAPER = Path(__file__).resolve().parents[2] / "configs" / "paper.yaml"
STROKE_AMPLITUDE_M = 1.0     # the cosine runs from -0.5 m to +0.5 m
FS45 = ["plant.friction.static_n=45"]
FC20_FS45 = ["plant.friction.coulomb_n=20", "plant.friction.static_n=45"]
COMPENSATED = ["controller.friction_compensation=true"]


@cache
def run(*overrides: str) -> dict:
    config = load_config(PAPER, list(overrides))
    assert config.loop.period_s == 0.001
    outcome = simulate(config)
    return outcome.summary | {"trip": outcome.trip}


def test_eq16_without_friction_tracks_within_6_mm() -> None:
    summary = run()                                   # reference sim: 1.4 mm
    assert summary["trip"] is None
    assert summary["max_abs_error_m"] < 6e-3
    assert summary["simulated_s"] == pytest.approx(2.0)


def test_eq19_simplified_tracks_within_6_mm() -> None:
    summary = run("controller.name=eq19")             # reference sim: 5.0 mm
    assert summary["trip"] is None
    assert summary["max_abs_error_m"] < 6e-3


def test_eq24_pressure_free_within_9_mm_and_more_violent() -> None:
    # (24) runs ahead near the end and reaches the +0.5 m end stop at ~0.2 m/s at t = 1.93 s,
    # which the default braking margin refuses (see the next test); the paper has no soft limits.
    summary = run("controller.name=eq24", "safety.braking_mps2=1000")   # reference: 5.1 mm, 0.12 m/s
    assert summary["trip"] is None
    assert summary["max_abs_error_m"] <= 9e-3
    assert summary["max_abs_velocity_error_mps"] > 3 * run()["max_abs_velocity_error_mps"]


def test_eq24_approaching_the_end_stop_fast_trips_the_soft_limit() -> None:
    summary = run("controller.name=eq24")
    assert summary["trip"] is not None and summary["trip"].startswith("soft limit")


def test_eq16_with_coulomb_20_static_30_errs_above_2_5_percent() -> None:
    summary = run("plant.friction.coulomb_n=20", "plant.friction.static_n=30")   # reference: 25.8 mm
    assert summary["trip"] is None
    assert summary["max_abs_error_m"] > 0.025 * STROKE_AMPLITUDE_M
    assert summary["stuck_time_s"] > 0.05                                        # stuck ~0.1 s at start


@pytest.mark.parametrize("friction", [FS45, FC20_FS45], ids=["Fs45", "Fc20_Fs45"])
def test_friction_compensation_halves_the_error(friction: list[str]) -> None:
    without = run(*friction)          # reference: 19.4 / 26.9 mm
    with_fc = run(*friction, *COMPENSATED)   # reference: 3.8 / 13.2 mm
    assert without["trip"] is None and with_fc["trip"] is None
    assert with_fc["max_abs_error_m"] <= 0.5 * without["max_abs_error_m"]
    assert with_fc["stuck_time_s"] < without["stuck_time_s"]


def test_uncompensated_coulomb_offset_matches_the_closed_form() -> None:
    # READING.md: an uncompensated Coulomb force leaves an offset of about 3 Fc / (M p^2).
    fc, mass, pole = 20.0, 10.0, 15.0
    summary = run(f"plant.friction.coulomb_n={fc}")
    expected = 3 * fc / (mass * pole**2)                      # 26.7 mm
    assert summary["max_abs_error_m"] == pytest.approx(expected, rel=0.15)


def test_two_valve_laws_track_like_their_five_port_counterparts() -> None:
    two = ["plant.valve.layout=two_three_port"]
    assert run(*two, "controller.name=eq17")["max_abs_error_m"] < 6e-3
    assert run(*two, "controller.name=eq20")["max_abs_error_m"] < 6e-3


def test_modelled_sensors_change_the_frictionless_result_little() -> None:
    ideal = run()["max_abs_error_m"]
    modelled = run("simulate.sensors=modelled")["max_abs_error_m"]
    assert abs(modelled - ideal) < 0.5e-3


@pytest.mark.parametrize("friction", [[], FC20_FS45], ids=["frictionless", "fc20_fs45"])
def test_plain_python_and_numba_plants_give_the_same_run(friction: list[str]) -> None:
    """simulate.plant_kernel picks the integrator's speed, never its result."""
    runs = {}
    for kernel in ("python", "numba"):
        outcome = simulate(load_config(PAPER, friction + [f"simulate.plant_kernel={kernel}"]))
        runs[kernel] = [r.true_position_m for r in outcome.result.records]
    assert len(runs["python"]) == len(runs["numba"]) > 2000
    assert max(abs(a - b) for a, b in zip(runs["python"], runs["numba"], strict=True)) < 1e-9
