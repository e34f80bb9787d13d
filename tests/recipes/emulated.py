"""A short `rig run` in this process against the emulator's node on python-can's `virtual` bus, in lockstep
(each cycle waits for its answers: nothing depends on how fast a shared machine runs the two threads)."""

from __future__ import annotations

import itertools
import os
import threading
from pathlib import Path

from rig.config import RigConfig, load_config
from rig.emulate import build_node, node_params, open_port
from rig.outcome import RunOutcome
from rig.run import run

ROOT = Path(__file__).resolve().parents[2]
_channels = itertools.count()
LOCKSTEP = ["loop.lockstep=true", "loop.realtime.enabled=false", "trajectory.approach.enabled=false",
            "safety.widen=[heartbeat_timeout_s]", "safety.heartbeat_timeout_s=3", "emulator.heartbeat_timeout_s=3",
            "devices.consumer_heartbeat_s=3"]


def emulated_config(*overrides: str) -> RigConfig:
    channel = f"recipe-{os.getpid()}-{next(_channels)}"
    return load_config(ROOT / "configs" / "emulator-udp.yaml",
                       ["can.interface=virtual", f"can.channel={channel}", "can.bitrate=1000000", *LOCKSTEP, *overrides])


def run_on_emulator(config: RigConfig, log_path: Path | None = None, duration_s: float = 0.3) -> RunOutcome:
    node = build_node(config, open_port(config, node_params(config)))
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop.is_set,), daemon=True)
    thread.start()
    try:
        return run(config, duration_s=duration_s, log_path=log_path, write_log=log_path is not None, progress=False)
    finally:
        stop.set()
        thread.join(10)
        node.port.close()
