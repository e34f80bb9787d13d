"""`rig bus replay --only-master` of a logged lockstep run against a fresh lockstep emulator (same seed),
captured by `rig bus dump`: the emulator's encoder answers the replayed SYNCs and setpoints with the
positions of the logged run. udp_multicast inside a private network namespace.
"""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import cantools
import numpy as np
import pytest

from drivers.protocol import DEFAULT_DBC
from logs.can_trace import export_can, read_trace
from logs.reader import read_run
from logs.schema import FLAG_RX
from rig.process import stop_process
from tests.system.netns import NetNs
from tests.system.rig_processes import UDP_CONFIG, _read_line, overrides, rig_argv, run_rig, start_emulator

pytestmark = [pytest.mark.system, pytest.mark.netns, pytest.mark.slow]

# As rig test gives lockstep cases: the watchdogs run on wall time, the model waits for each SYNC.
LOCKSTEP = ["loop.realtime.enabled=false", "safety.widen=[heartbeat_timeout_s]", "safety.heartbeat_timeout_s=3",
            "emulator.heartbeat_timeout_s=3", "devices.consumer_heartbeat_s=3"]
ENCODER_ID = 0x190


def encoder_positions(messages) -> np.ndarray:
    """Positions (counts) of the encoder's TPDOs, in order."""
    database = cantools.database.load_file(str(DEFAULT_DBC))
    return np.array([database.decode_message(ENCODER_ID, data)["Position"] for data in messages], dtype=float)


def logged_encoder_positions(log: Path) -> np.ndarray:
    frames = read_run(log).frames
    order = np.argsort(frames.timestamp_s, kind="stable")
    raw = frames.data.tobytes()
    return encoder_positions(raw[frames.offset[i] : frames.offset[i] + frames.dlc[i]] for i in order
                             if frames.arbitration_id[i] == ENCODER_ID and frames.flags[i] & FLAG_RX)


def test_only_master_replay_of_a_lockstep_run_drives_a_fresh_emulator_the_same_way(netns: NetNs,
                                                                                   tmp_path: Path) -> None:
    log, trace, capture = tmp_path / "run.mcap", tmp_path / "run.blf", tmp_path / "capture.log"
    emulator = start_emulator(netns, UDP_CONFIG, "--lockstep", *overrides(LOCKSTEP))
    try:
        result = run_rig(netns, log, *overrides(LOCKSTEP + ["loop.lockstep=true"]), "--quiet")
    finally:
        stop_process(emulator)
    assert result.returncode == 0, result.stderr
    export_can(log, trace)

    emulator = start_emulator(netns, UDP_CONFIG, "--lockstep", *overrides(LOCKSTEP))
    dump = netns.popen(rig_argv("bus", "dump", str(UDP_CONFIG), str(capture)), stdout=subprocess.PIPE,
                       stderr=subprocess.PIPE, text=True)
    try:
        assert "capturing" in _read_line(dump, 30.0)
        # A quarter of the pace: the lockstep model moves per SYNC whatever the pace, and an emulator held up
        # on this loaded machine must not overflow its socket's queue (lost SYNCs are lost model steps).
        replay = netns.run(rig_argv("bus", "replay", str(trace), str(UDP_CONFIG), "--only-master", "--speed", "0.25"),
                           timeout=120)
        dump.send_signal(signal.SIGINT)
        dump_out, dump_err = dump.communicate(timeout=30)
    finally:
        stop_process(dump)
        emulator_out, _ = stop_process(emulator)
    assert replay.returncode == 0, replay.stderr
    assert "0 send errors" in replay.stdout and "valves sent their safe command" in replay.stdout
    assert dump.returncode == 0, dump_err
    assert "Encoder_Position" in dump_out and "SYNC" in dump_out

    logged = logged_encoder_positions(log)
    replayed = encoder_positions(bytes(m.data) for m in read_trace(capture) if m.arbitration_id == ENCODER_ID)
    syncs_in_log = int(np.count_nonzero(read_run(log).frames.arbitration_id == 0x080))
    assert f"{syncs_in_log} SYNCs served" in emulator_out, (replay.stdout, dump_out, emulator_out)
    assert len(replayed) == len(logged) > 1500
    resolution_m = 1e-6     # configs/emulator-udp.yaml: emulator.sensors.encoder_resolution_m
    difference_m = np.max(np.abs(replayed - logged)) * resolution_m
    assert difference_m < 1e-4, f"replayed positions differ by {difference_m * 1e3:.3f} mm"
    assert np.ptp(logged) * resolution_m > 0.5      # the piston moved: the cosine's full stroke
