"""`rig run` against `rig emulate`, separate processes over udp_multicast in a private netns.

Tracking must match `rig simulate` with the same sensor models (within 2 mm in real
time, 0.1 mm in lockstep), and every fault path must end safe, non-zero and with
a readable log.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest

from logs.reader import read_run
from logs.record import LoopState
from rig.config import load_config
from rig.simulate import simulate
from tests.system.netns import NetNs
from tests.system.rig_processes import (
    UDP_CONFIG,
    last_valve_setpoint,
    longest_stall_at,
    overrides,
    run_rig,
    skipped_share,
    start_emulator,
    start_rig,
    stop,
    timing_stall,
    wait_for_log_growth,
)

pytestmark = [pytest.mark.system, pytest.mark.netns, pytest.mark.slow]

FRICTION_COMPENSATED = ["plant.friction.static_n=45", "plant.friction.coulomb_n=20",
                        "controller.friction_compensation=true"]


def simulated_positions(sets: list[str]) -> tuple[np.ndarray, np.ndarray]:
    config = load_config(UDP_CONFIG, sets + ["simulate.sensors=modelled"])
    records = simulate(config).result.records
    return np.array([r.t_s for r in records]), np.array([r.position_m for r in records])


def logged_positions(log: Path) -> tuple[np.ndarray, np.ndarray]:
    run = read_run(log)
    assert run.complete, run.read_error
    tracking = run.cycles["state"] == int(LoopState.RUN)     # not the closing safe-command record
    return run.cycles["t_s"][tracking], run.cycles["position_m"][tracking]


def max_difference(run: tuple[np.ndarray, np.ndarray], sim: tuple[np.ndarray, np.ndarray]) -> float:
    """Compared at the run's cycle times: a real-time run skips the slots it woke too late for.

    How many it skipped is the machine's (a slow or loaded VM skips more, each slot held, never burst);
    the run must still cover the whole trajectory at better than half the rate to say anything.
    """
    t, x = run
    assert t.size > 1000 and t[-1] > 1.99, (t.size, t[-1] if t.size else None)
    return float(np.max(np.abs(x - np.interp(t, *sim))))


# Plain commands: both processes ask for real time by default (SCHED_FIFO, the emulator on the
# first CPU and the loop on the last, locked memory), and configs/emulator-udp.yaml allows 50 ms
# of sensor silence (the VM stalls a vCPU for up to ~10 ms now and then).


def track(netns: NetNs, tmp_path: Path, sets: list[str], lockstep: bool) -> tuple[dict, float]:
    flag = ["--lockstep"] if lockstep else []
    emulator = start_emulator(netns, UDP_CONFIG, *flag, *overrides(sets))
    try:
        tmp_path.mkdir(parents=True, exist_ok=True)
        log = tmp_path / "run.mcap"
        rig_sets = sets + [f"loop.lockstep={str(lockstep).lower()}"]
        result = run_rig(netns, log, *overrides(rig_sets), "--quiet")
    finally:
        stop(emulator)
    assert result.returncode == 0, result.stderr
    return result.summary, max_difference(logged_positions(log), simulated_positions(sets))


REAL_TIME_CASES = [pytest.param([], id="eq16"), pytest.param(FRICTION_COMPENSATED, id="eq16_fc_fs45_fc20")]
REAL_TIME_ATTEMPTS = 3
SAME_STALL_S = 5e-3      # the longest stalls of all attempts this close together: one cause, in the code


# The bound compares a run with the ideal-timed simulation; a vCPU held for several milliseconds near a
# stick-slip breakaway moves the cylinder by millimetres, physically, so such a run says little about the
# loop (the lockstep test covers the logic exactly).


@pytest.mark.realtime
@pytest.mark.parametrize("sets", REAL_TIME_CASES)
def test_real_time_run_tracks_like_the_simulation(netns: NetNs, tmp_path: Path, sets: list[str]) -> None:
    """Within 2 mm; a run beyond it is excused (and repeated) only when the VM stalled it.

    A run whose loop skipped slots cannot be compared with the simulation, which skips none (near a
    stick-slip breakaway a few milliseconds of held valve move the cylinder by millimetres,
    physically): when every attempt stalled the machine gave no real time and the test is skipped.
    Unless the stalls are the code's: one that comes every run at the same moment (as numpy's first
    percentile once did, one second in) fails.
    """
    stalled, stalls_at = [], []
    for attempt in range(REAL_TIME_ATTEMPTS):
        summary, difference = track(netns, tmp_path / f"attempt{attempt}", sets, lockstep=False)
        assert summary["trips"] == []
        if difference < 2e-3:
            return
        log = tmp_path / f"attempt{attempt}" / "run.mcap"
        stall = timing_stall(log)
        assert stall is not None, f"run vs simulate differ by {difference * 1e3:.3f} mm with clean timing"
        stalled.append(f"{difference * 1e3:.2f} mm after {stall} ({skipped_share(log):.1%} of its slots)")
        stalls_at.append(longest_stall_at(log))
    what = f"beyond 2 mm in all {REAL_TIME_ATTEMPTS} attempts, each stalled: " + "; ".join(stalled)
    known = [t for t in stalls_at if t is not None]
    if len(known) == len(stalls_at) and max(known) - min(known) < SAME_STALL_S:
        pytest.fail(f"{what}; the longest stall of every attempt came at t = {known[0]:.3f} s: the code's")
    pytest.skip(f"the machine could not give real time while it ran: {what}")


# Issue #9: the force observer (its modes switch on the encoder counts, so any difference in the
# sensor stream would show), on the cosine and on a move and hold, and the PVA baseline.
OBSERVER_FS45_FC20 = ["plant.friction.static_n=45", "plant.friction.coulomb_n=20",
                      "controller.friction_compensation=observer"]
MOVE_AND_HOLD = ["trajectory.kind=point_to_point", "trajectory.start_m=-0.5", "trajectory.end_m=-0.2",
                 "trajectory.duration_s=1", "trajectory.hold_s=1"]
LOCKSTEP_CASES = [
    pytest.param([], id="eq16"),
    pytest.param(FRICTION_COMPENSATED, id="eq16_fc_fs45_fc20"),
    pytest.param(OBSERVER_FS45_FC20, id="eq16_observer_fs45_fc20"),
    pytest.param(OBSERVER_FS45_FC20 + MOVE_AND_HOLD, id="eq16_observer_move_and_hold"),
    pytest.param(["controller.name=pid"] + MOVE_AND_HOLD, id="pid_move_and_hold"),
    # Catalogue devices that cannot map the SYNC-counter byte: every TPDO one byte short, matched by arrival.
    pytest.param([f"devices.{role}.sync_counter=false" for role in ("encoder", "pressures", "valve_a")],
                 id="eq16_devices_without_sync_counter"),
]


@pytest.mark.parametrize("sets", LOCKSTEP_CASES)
def test_lockstep_run_matches_the_simulation(netns: NetNs, tmp_path: Path, sets: list[str]) -> None:
    summary, difference = track(netns, tmp_path, sets, lockstep=True)
    assert summary["frames_lost"] == 0
    assert difference < 1e-4, f"lockstep run vs simulate differ by {difference * 1e3:.4f} mm"


def last_valve_command(log: Path) -> tuple[int, float]:
    """Control word and setpoint of the last valve setpoint frame the rig sent."""
    control, setpoint, _ = last_valve_setpoint(log)
    return control, setpoint


def test_emulator_killed_mid_run_trips_on_staleness_and_ends_safe(netns: NetNs, tmp_path: Path) -> None:
    emulator = start_emulator(netns, )
    log = tmp_path / "killed.mcap"
    rig = start_rig(netns, log, "--duration", "20")
    try:
        wait_for_log_growth(log)
        time.sleep(1.5)
        emulator.kill()
        out, err = rig.communicate(timeout=30)
    finally:
        stop(emulator)
        stop(rig)
    assert rig.returncode == 1
    assert "stale" in err or "heartbeat" in err, err
    control, setpoint = last_valve_command(log)
    assert control & 1 == 0 and setpoint == 0.0          # disabled at the safe setpoint
    run = read_run(log)
    assert run.complete
    assert any(e.kind.startswith("trip") for e in run.events)


def test_trajectory_beyond_soft_limits_is_refused(netns: NetNs, tmp_path: Path) -> None:
    emulator = start_emulator(netns)
    try:
        result = run_rig(netns, tmp_path / "refused.mcap", "--set", "safety.soft_limits_m=[-0.45,0.45]")
    finally:
        stop(emulator)
    assert result.returncode == 1
    assert "refused before start" in result.stderr


def test_stuck_encoder_trips_the_following_error(netns: NetNs, tmp_path: Path) -> None:
    emulator = start_emulator(netns, UDP_CONFIG, "--fault", "stuck_encoder_after_s=0.5", )
    try:
        result = run_rig(netns, tmp_path / "stuck.mcap")
    finally:
        stop(emulator)
    assert result.returncode == 1
    assert "following error" in result.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signals_stop_safe_and_close_the_log(netns: NetNs, tmp_path: Path, sig: signal.Signals) -> None:
    emulator = start_emulator(netns, )
    log = tmp_path / f"{sig.name}.mcap"
    rig = start_rig(netns, log, "--duration", "20")
    try:
        wait_for_log_growth(log)
        time.sleep(1.5)
        rig.send_signal(sig)
        time.sleep(0.05)
        rig.send_signal(sig)                 # a second Ctrl-C must not skip the safe path
        out, err = rig.communicate(timeout=30)
    finally:
        stop(emulator)
        stop(rig)
    assert rig.returncode == 1, err
    assert f"e-stop: {sig.name}" in err
    control, setpoint = last_valve_command(log)
    assert control & 1 == 0 and setpoint == 0.0
    run = read_run(log)
    assert run.complete and len(run.cycles["t_s"]) > 500


def test_a_system_run_log_reports_and_converts_to_rerun(netns: NetNs, tmp_path: Path) -> None:
    from logs.report import report
    from logs.rerun_convert import save_rrd
    from tests.logs.test_logs_rerun import rrd_rows

    summary, _ = track(netns, tmp_path, [], lockstep=True)
    log = tmp_path / "run.mcap"
    from_log = report(log)
    for key in ("max_abs_error_m", "rms_error_m", "frames_lost", "overruns", "cycles"):
        assert from_log[key] == pytest.approx(summary[key], rel=1e-9), key
    rows = rrd_rows(save_rrd(log, tmp_path / "run.rrd"))
    cycles = int(np.sum(read_run(log).cycles["state"] == int(LoopState.RUN)))
    assert rows[("/error/position", "Scalars:scalars")] >= cycles
    assert rows[("/events", "TextLog:text")] == len(read_run(log).events)
    assert any(entity.startswith("/view/") for entity, _ in rows)
