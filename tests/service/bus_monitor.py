"""A bus monitor for the service's system tests and bench: `python -m tests.service.bus_monitor CONFIG`.

Prints one line per valve setpoint frame that disables the amplifier: `SAFE <unix time> <id>` (the frame's
kernel receive stamp on the wall clock, which is the same inside and outside a network namespace), and
`VALVE_SAFE <unix time> <id>` for a valve's own EMCY 0x8130 (the rig's heartbeat lost: it went safe by
itself), after a first line `ready`.
"""

from __future__ import annotations

import sys
import time

import can

from drivers.protocol import CanProtocol, ControlWord
from rig.build import node_ids
from rig.config import load_config

HEARTBEAT_LOST = (0x8130).to_bytes(2, "little")   # the valve's EMCY: the rig's heartbeat lost, valve safe


def _stamp(frame: can.Message) -> float:
    """When the frame reached the bus: the kernel's receive stamp (udp_multicast, socketcan), not when this
    process got round to reading it, which a loaded machine delays past the service's answer."""
    return frame.timestamp if frame.timestamp > 1e9 else time.time()


def main() -> None:
    config = load_config(sys.argv[1])
    nodes = node_ids(config.can.nodes)
    protocol = CanProtocol(nodes)
    setpoints = set(protocol.ids.valve_setpoint)
    valve_emcy = {0x080 + n for n in (nodes.valve_a, nodes.valve_b) if n is not None}
    bus = can.Bus(**config.can.bus_kwargs())
    print("ready", flush=True)
    enabled: dict[int, bool] = {}
    try:
        while True:
            frame = bus.recv(1.0)
            if frame is None:
                continue
            if frame.arbitration_id in valve_emcy and bytes(frame.data[:2]) == HEARTBEAT_LOST:
                print(f"VALVE_SAFE {_stamp(frame):.6f} {frame.arbitration_id:#05x}", flush=True)
                continue
            if frame.arbitration_id not in setpoints:
                continue
            codec = protocol.codec_for_id(frame.arbitration_id)
            values = codec.decode(bytes(frame.data))
            on = bool(int(values[codec.index("ControlWord")]) & ControlWord.ENABLE)
            if enabled.get(frame.arbitration_id, False) and not on:
                print(f"SAFE {_stamp(frame):.6f} {frame.arbitration_id:#05x}", flush=True)
            elif on and not enabled.get(frame.arbitration_id, False):
                print(f"ENABLED {_stamp(frame):.6f} {frame.arbitration_id:#05x}", flush=True)
            enabled[frame.arbitration_id] = on
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()


if __name__ == "__main__":
    main()
