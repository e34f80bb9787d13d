"""rig commission against the in-process plant (--sim): the same steps, loop and safety, no bus.

The rig's config knows the paper's plant; the "true" plant (emulator.plant.*, emulator.sensors.*)
differs in mass, friction and its profile, valve null offset and dead band, and encoder zero.
Every figure is identified from the physics, compared here with the truth it never read.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import pytest
import yaml

from logs.reader import read_run
from rig.commission.runner import commission
from rig.config import load_config
from rig.simulate import simulate

MAX_SPOOL = 1.0e-3
TRUTH = {
    "mass_kg": 12.5,
    "friction": {"static_n": 35.0, "coulomb_n": 22.0, "viscous_nspm": 18.0,
                 "static_profile": [[-0.35, 28.0], [0.35, 42.0]]},
    "valve": {"null_offset_m": -7.0e-5, "dead_band_m": 2.5e-5},
}
ZERO_COUNTS = -8500


def write_config(tmp_path: Path, **extra) -> Path:
    config = {
        "plant": {"initial": {"position_m": 0.05, "pressure_a_pa": 3.2e5, "pressure_b_pa": 3.3e5}},
        "emulator": {"plant": TRUTH, "sensors": {"encoder_zero_counts": ZERO_COUNTS, "pressure_noise_pa": 250.0,
                                                 "seed": 11}},
        "logging": {"directory": str(tmp_path / "runs")},
    }
    for key, value in extra.items():
        node = config
        *parents, last = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def run(tmp_path: Path, steps: list[str], overrides: list[str] = (), **extra):
    config = write_config(tmp_path, **extra)
    calibration = tmp_path / "rig.calibration.yaml"
    out = io.StringIO()
    outcome = commission(config, list(overrides), steps, calibration, sim=True, assume_yes=True, progress=False,
                         out=out)
    return outcome, calibration, config


def test_valve_recovers_null_offset_and_dead_band(tmp_path: Path) -> None:
    outcome, calibration, _ = run(tmp_path, ["sensors", "valve"])
    assert outcome.error is None, outcome.error
    found = yaml.safe_load(calibration.read_text())
    valve = found["plant"]["valve"]
    assert abs(valve["null_offset_m"] - TRUTH["valve"]["null_offset_m"]) < 0.02 * MAX_SPOOL
    assert abs(valve["dead_band_m"] - TRUTH["valve"]["dead_band_m"]) < 0.02 * MAX_SPOOL
    # The measurements behind the values, and one readable log per motion.
    assert found["commissioning"]["sensors"]["pressure_noise_pa"]["a"] == pytest.approx(250.0, rel=0.3)
    assert {"upper_edge_m", "lower_edge_m", "date"} <= set(found["commissioning"]["valve"])
    logs = sorted((tmp_path / "runs").glob("*commission-valve-*.mcap"))
    assert len(logs) >= 4
    assert read_run(logs[0]).complete


def test_two_valve_rig_recovers_the_null_offset_and_passes_the_direction_check(tmp_path: Path) -> None:
    """Two 3-port valves with the same null offset and dead band: B gets the mirror of A's opening, each
    compensated. Mirroring A's command gave B twice the offset the wrong way: both chambers filled and the
    direction check said the encoder did not change."""
    outcome, calibration, _ = run(tmp_path, ["valve"], ["plant.valve.layout=two_three_port", "controller.name=eq17"])
    assert outcome.error is None, outcome.error
    valve = yaml.safe_load(calibration.read_text())["plant"]["valve"]
    assert abs(valve["null_offset_m"] - TRUTH["valve"]["null_offset_m"]) < 0.02 * MAX_SPOOL
    assert abs(valve["dead_band_m"] - TRUTH["valve"]["dead_band_m"]) < 0.02 * MAX_SPOOL


def test_reversed_valve_stops_and_names_the_sign(tmp_path: Path) -> None:
    outcome, _, _ = run(tmp_path, ["sensors", "valve"], ["emulator.faults.reversed_valve=true"])
    assert outcome.error is not None and "valve is reversed" in outcome.error
    assert "flip the valve's command sign" in outcome.error
    last = read_run(sorted((tmp_path / "runs").glob("*.mcap"))[-1]).cycles
    assert last["sent_a_m"][-1] == 0.0                    # the valve left safe


def test_encoder_that_does_not_change_stops(tmp_path: Path) -> None:
    outcome, _, _ = run(tmp_path, ["valve"], ["emulator.faults.stuck_encoder_after_s=0"])
    assert outcome.error is not None and "encoder does not change" in outcome.error


def test_supply_absent_stops_before_anything_moves(tmp_path: Path) -> None:
    outcome, calibration, _ = run(tmp_path, ["sensors", "valve"], ["emulator.plant.supply_pa=1.03e5"])
    assert outcome.error is not None and "supply pressure absent" in outcome.error
    assert not calibration.exists()
    assert not list((tmp_path / "runs").glob("*commission-valve-*.mcap"))


def test_settings_typo_is_one_line(tmp_path: Path) -> None:
    outcome, _, _ = run(tmp_path, ["sensors"], ["commissioning.settings.sensor_s=1"])
    assert outcome.error is not None and "commissioning.settings.sensor_s: unknown setting" in outcome.error


@pytest.mark.slow
def test_end_stop_not_found_within_the_configured_stroke(tmp_path: Path) -> None:
    outcome, _, _ = run(tmp_path, ["valve", "stroke"], ["emulator.plant.stroke_m=1.4"])
    assert outcome.error is not None and "no positive end stop within" in outcome.error


@pytest.mark.slow
def test_all_recovers_the_plant_and_tracks_better_with_the_calibration(tmp_path: Path) -> None:
    outcome, calibration, config_path = run(tmp_path, ["sensors", "valve", "stroke", "friction", "tune"])
    assert outcome.error is None, outcome.error
    found = yaml.safe_load(calibration.read_text())
    plant, friction = found["plant"], found["plant"]["friction"]
    assert plant["mass_kg"] == pytest.approx(TRUTH["mass_kg"], rel=0.15)
    assert friction["coulomb_n"] == pytest.approx(TRUTH["friction"]["coulomb_n"], rel=0.15)
    assert friction["viscous_nspm"] == pytest.approx(TRUTH["friction"]["viscous_nspm"], rel=0.30)
    # Static friction along the stroke: each measured point against the true profile there.
    for x, force in friction["static_profile"]:
        truth = 28.0 + (42.0 - 28.0) * (min(max(x, -0.35), 0.35) + 0.35) / 0.7
        assert force == pytest.approx(truth, rel=0.15)
    assert abs(found["calibration"]["encoder_zero_counts"] - ZERO_COUNTS) * 1e-6 < 0.5e-3
    lo, hi = found["safety"]["soft_limits_m"]
    assert -0.5 < lo < -0.4 and 0.4 < hi < 0.5
    assert found["controller"]["poles"][0] < 0
    # The paper's case scaled into the soft limits, on the true plant, without and with the calibration.
    case = ["simulate.sensors=modelled", "trajectory.amplitude_m=0.4", "plant.initial.position_m=-0.4"]
    without = simulate(load_config(config_path, case)).summary
    with_cal = simulate(load_config(config_path, case, calibration)).summary
    print(f"paper case: max |e| without {without['max_abs_error_m'] * 1e3:.2f} mm, "
          f"with the calibration {with_cal['max_abs_error_m'] * 1e3:.2f} mm")
    assert with_cal["max_abs_error_m"] < without["max_abs_error_m"]
    assert math.isfinite(with_cal["rms_error_m"])


@pytest.mark.slow
def test_the_papers_frictionless_plant_commissions(tmp_path: Path) -> None:
    # configs/paper.yaml as it stands: no friction, and its initial pressures push the piston away at once
    # with the valve disabled; the closed chambers then swing it on their air springs between motions.
    config = tmp_path / "rig.yaml"
    paper = yaml.safe_load((Path(__file__).resolve().parents[2] / "configs" / "paper.yaml").read_text())
    paper["logging"] = {"directory": str(tmp_path / "runs")}
    config.write_text(yaml.safe_dump(paper))
    calibration = tmp_path / "rig.calibration.yaml"
    outcome = commission(config, [], ["sensors", "valve", "stroke", "friction"], calibration, sim=True,
                         assume_yes=True, progress=False, out=io.StringIO())
    assert outcome.error is None, outcome.error
    found = yaml.safe_load(calibration.read_text())
    assert found["commissioning"]["valve"]["rate_threshold_pas"] < 1e4     # the motion was not taken for noise
    assert found["plant"]["mass_kg"] == pytest.approx(10.0, rel=0.05)
