"""`rig commission` against `rig emulate`, separate processes over udp_multicast in a private netns.

The emulator integrates a plant the rig's config does not know (mass, friction and its
profile, valve null offset and dead band, encoder zero: emulator.plant.* / emulator.sensors.*);
`rig commission CONFIG all --yes` in lockstep must recover them from the physics, and a
following `rig run` of the paper's case must track better with the calibration than without.
Each bad situation must stop with one line saying what is wrong, exit 1, the valve safe.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
import yaml

from logs.reader import read_run
from tests.system.netns import NetNs
from tests.system.rig_processes import ROOT, UDP_CONFIG, rig_argv, run_rig, start_emulator, stop

pytestmark = [pytest.mark.system, pytest.mark.netns, pytest.mark.slow]

MAX_SPOOL = 1.0e-3
TRUTH = {
    "mass_kg": 15.0,
    "friction": {"static_n": 42.0, "coulomb_n": 24.0, "viscous_nspm": 22.0,
                 "static_profile": [[-0.4, 36.0], [0.4, 48.0]]},
    "valve": {"null_offset_m": 8.0e-5, "dead_band_m": 3.5e-5},
}
ZERO_COUNTS = 15000


def write_config(tmp_path: Path, **emulator) -> Path:
    config = yaml.safe_load(UDP_CONFIG.read_text())
    config["plant"]["initial"] = {"position_m": -0.2, "velocity_mps": 0.0, "pressure_a_pa": 3.5e5, "pressure_b_pa": 3.5e5}
    config["trajectory"].update({"amplitude_m": 0.4, "offset_m": 0.0})          # the paper's cosine inside the stops
    config["emulator"]["plant"] = emulator.pop("plant", TRUTH)
    config["emulator"]["sensors"].update({"encoder_zero_counts": ZERO_COUNTS, "pressure_noise_pa": 200.0})
    config["emulator"].update(emulator)
    config["logging"] = {"enabled": True, "directory": str(tmp_path / "runs")}
    # Lockstep runs its heartbeat watchdogs on wall time: on a shared CI machine a process may be starved
    # for a second between two frames (measured: load 12-25 on 2 CPUs, 'heartbeat of encoder late for
    # 1.046 s', the valve's consumer EMCY 0x8130), so every watchdog gets 2 s instead of 0.3 s: the rig's
    # (widened past its ordinary 1 s), the emulator's and the valves' consumer time written at bring-up.
    config["safety"].update({"heartbeat_timeout_s": 2.0, "widen": ["heartbeat_timeout_s"]})
    config["emulator"]["heartbeat_timeout_s"] = 2.0
    config.setdefault("devices", {})["consumer_heartbeat_s"] = 2.0
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def commission(netns: NetNs, config: Path, *args: str, timeout_s: float = 1500.0) -> subprocess.CompletedProcess:
    """`all` takes 3-4 minutes on an idle machine, more than 10 on a loaded one (measured): a guard against hangs."""
    return netns.run(rig_argv("commission", str(config), *args, "--yes", "--quiet", "--set", "loop.lockstep=true"),
                     timeout=timeout_s, cwd=ROOT)


def with_emulator(netns: NetNs, config: Path, fn, *emulate_args: str):
    emulator = start_emulator(netns, config, "--lockstep", *emulate_args)
    try:
        return fn()
    finally:
        stop(emulator)


def test_all_recovers_the_plant_and_the_calibrated_run_tracks_better(netns: NetNs, tmp_path: Path) -> None:
    config = write_config(tmp_path)
    report = tmp_path / "report"
    done = with_emulator(netns, config, lambda: commission(netns, config, "all", "--report", str(report)))
    assert done.returncode == 0, done.stderr[-2000:] + done.stdout[-2000:]
    calibration = tmp_path / "rig.calibration.yaml"
    found = yaml.safe_load(calibration.read_text())
    plant, friction = found["plant"], found["plant"]["friction"]
    print(yaml.safe_dump({k: v for k, v in found.items() if k != "commissioning"}, sort_keys=False))
    assert abs(plant["valve"]["null_offset_m"] - TRUTH["valve"]["null_offset_m"]) < 0.02 * MAX_SPOOL
    assert friction["static_n"] == pytest.approx(42.0, rel=0.15)       # the profile's mean over the middle
    assert friction["coulomb_n"] == pytest.approx(TRUTH["friction"]["coulomb_n"], rel=0.15)
    assert friction["viscous_nspm"] == pytest.approx(TRUTH["friction"]["viscous_nspm"], rel=0.30)
    assert plant["mass_kg"] == pytest.approx(TRUTH["mass_kg"], rel=0.15)
    assert abs(found["calibration"]["encoder_zero_counts"] - ZERO_COUNTS) * 1e-6 < 0.5e-3
    assert len(found["safety"]["soft_limits_m"]) == 2 and found["controller"]["poles"][0] < 0
    assert {"sensors", "valve", "stroke", "friction", "tune", "bus"} <= set(found["commissioning"])
    assert (report / "index.html").exists() and list(report.glob("*.png"))

    # The paper's case on a fresh emulator (same true plant), without and with the calibration.
    def paper_run(name: str, *args: str) -> dict:
        log = tmp_path / f"{name}.mcap"
        result = with_emulator(netns, config, lambda: run_rig(netns, log, "--set", "loop.lockstep=true", "--quiet",
                                                             *args, config=config))
        assert result.returncode == 0, result.stderr[-2000:]
        run = read_run(log)
        assert run.calibration.get("encoder_zero_counts") == (found["calibration"]["encoder_zero_counts"] if args else 0)
        return result.summary

    without = paper_run("without")
    calibrated = paper_run("with", "--calibration", str(calibration))
    print(f"paper case over CAN (lockstep): max |e| without {without['max_abs_error_m'] * 1e3:.2f} mm "
          f"(rms {without['rms_error_m'] * 1e3:.2f}), with the calibration {calibrated['max_abs_error_m'] * 1e3:.2f} mm "
          f"(rms {calibrated['rms_error_m'] * 1e3:.2f})")
    assert calibrated["rms_error_m"] < without["rms_error_m"]
    assert calibrated["max_abs_error_m"] < without["max_abs_error_m"]


@pytest.mark.parametrize("case, step, sets, emulate, expected", [
    ("missing node", "bus", [], ["--set", "emulator.absent=[pressures]"], "pressures (node 0x20)"),
    ("reversed valve", "valve", [], ["--fault", "reversed_valve=true"], "valve is reversed"),
    ("encoder does not change", "valve", [], ["--fault", "stuck_encoder_after_s=0"], "encoder does not change"),
    ("supply absent", "sensors", [], ["--set", "emulator.plant.supply_pa=1.02e5"], "supply pressure absent"),
])
def test_bad_situations_stop_clearly_with_the_valve_safe(netns: NetNs, tmp_path: Path, case, step, sets, emulate,
                                                          expected) -> None:
    config = write_config(tmp_path)
    done = with_emulator(netns, config, lambda: commission(netns, config, step, *sets, timeout_s=240), *emulate)
    assert done.returncode == 1, (case, done.stdout, done.stderr)
    last = [line for line in done.stderr.strip().splitlines() if line.startswith("rig commission")][-1]
    assert "STOPPED" in last and expected in last, last
    assert "Traceback" not in done.stderr
    logs = sorted((tmp_path / "runs").glob("*.mcap"))
    if logs:   # every motion that ran ended with the safe command
        cycles = read_run(logs[-1]).cycles
        assert cycles["sent_a_m"][-1] == 0.0
    assert not (tmp_path / "rig.calibration.yaml").exists() or step != "bus"


def test_end_stop_not_found_within_the_configured_stroke(netns: NetNs, tmp_path: Path) -> None:
    config = write_config(tmp_path, plant={**TRUTH, "stroke_m": 1.3})      # the cylinder is longer than configured
    done = with_emulator(netns, config, lambda: commission(netns, config, "all"))
    assert done.returncode == 1, done.stderr[-2000:]
    assert "stroke: no positive end stop within 1.020 m" in done.stderr
    cycles = read_run(sorted((tmp_path / "runs").glob("*stroke*.mcap"))[-1]).cycles
    assert cycles["sent_a_m"][-1] == 0.0
