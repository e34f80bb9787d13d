"""A real run log for the trace tests: `rig run`'s own path (rig.run.run) against the emulator's node
on python-can's `virtual` bus, lockstep, in this process; a bystander adds remote frames.

Only the rig's frames are in the log (it hears its devices' ids): bring-up (NMT, SDO), SYNCs,
setpoints, heartbeats both ways, the devices' TPDOs, and remote frames at the encoder's id.
"""

from __future__ import annotations

import itertools
import threading
import time
from pathlib import Path

import can

from rig.config import RigConfig, load_config
from rig.emulate import build_node, node_params, open_port
from rig.run import run

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "emulator-udp.yaml"
_channels = itertools.count()


def lockstep_config(*sets: str) -> RigConfig:
    return load_config(CONFIG, [
        "can.interface=virtual", f"can.channel=traces-{next(_channels)}-{time.monotonic_ns()}", "can.bitrate=1000000",
        "loop.lockstep=true", "loop.realtime.enabled=false", "trajectory.duration_s=0.4",
        # two threads share one interpreter: lockstep timeouts as rig test gives them
        "safety.widen=[heartbeat_timeout_s]", "safety.heartbeat_timeout_s=3", "emulator.heartbeat_timeout_s=3", "devices.consumer_heartbeat_s=3",
        "devices.rpdo_deadline_s=0.5", "devices.sdo_timeout_s=2", *sets])


def logged_run(log: Path, *sets: str, remote_frame: bool = True) -> RigConfig:
    """Write the log of one short lockstep run to `log`; the config it ran with."""
    config = lockstep_config(*sets)
    node = build_node(config, open_port(config, node_params(config)))
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop.is_set,), daemon=True)
    thread.start()
    bystander = can.Bus(**config.can.bus_kwargs())
    remote = can.Message(arbitration_id=node_params(config).node_ids.encoder | 0x180, is_remote_frame=True, dlc=0,
                         is_extended_id=False)

    def ask_now_and_then() -> None:   # every 0.1 s: some land while the rig listens, whatever the machine's load
        while not stop.wait(0.1):
            bystander.send(remote)

    asker = threading.Thread(target=ask_now_and_then, daemon=True)
    if remote_frame:
        asker.start()
    try:
        outcome = run(config, log_path=log, write_log=True, progress=False)
    finally:
        stop.set()
        thread.join(5)
        if remote_frame:
            asker.join(5)
        node.port.close()
        bystander.shutdown()
    assert outcome.trip is None, outcome.trip
    return config
