"""A babbling node against the rig: what each foreign frame costs, and whether the loop keeps its deadlines.

1. In process: FrameRouter.dispatch per frame, an unknown id (the babble, counted and dropped)
   against a device's TPDO (decoded, range-checked, handed on), median of repeats.
2. Over udp_multicast in a private network namespace (real time, the README's plain commands):
   `rig emulate --fault babbling_id=0x010 --fault babbling_rate_hz=R` and a `rig run` per rate;
   lateness p99, compute p99, frames bad (the babble, counted), peak bus load, the trip if any.
   Rates above what keeps the bus under safety.max_bus_load (80 %) trip by design, naming it.

    .venv/bin/python -m bench.babble [--rates 0,500,1000,2000,6000] [--duration 5]
"""

from __future__ import annotations

import argparse
import tempfile
import timeit
from pathlib import Path

import can
import numpy as np

from drivers.protocol import CanProtocol, NodeIds
from drivers.router import FrameRouter
from rig.netns import network_namespace
from tests.system.rig_processes import UDP_CONFIG, run_rig, start_emulator, stop


def dispatch_cost_us() -> tuple[float, float]:
    """(unknown id, encoder TPDO): median microseconds per FrameRouter.dispatch."""
    from drivers.devices import Encoder

    protocol = CanProtocol(NodeIds())
    router = FrameRouter(protocol)
    router.attach(Encoder(protocol))
    babble = can.Message(arbitration_id=0x010, data=bytes(8), is_extended_id=False)
    tpdo = can.Message(arbitration_id=protocol.ids.encoder, data=bytes(protocol.codec_for_id(protocol.ids.encoder).length),
                       is_extended_id=False)
    n = 20_000
    costs = []
    for msg in (babble, tpdo):
        runs = timeit.repeat(lambda m=msg: router.dispatch(m), number=n, repeat=7)
        costs.append(float(np.median(runs)) / n * 1e6)
    return costs[0], costs[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", default="0,500,1000,2000,6000", help="babbling rates in Hz (0: no babble)")
    parser.add_argument("--duration", default="5")
    args = parser.parse_args()
    unknown_us, tpdo_us = dispatch_cost_us()
    print("1. FrameRouter.dispatch per frame (median of 7 x 20000)")
    print(f"   unknown id (babble) {unknown_us:6.2f} us    encoder TPDO {tpdo_us:6.2f} us")
    print()
    print(f"2. rig run against rig emulate with a babbling node (id 0x010), real time, {args.duration} s each")
    print(f"{'rate Hz':>8s}{'exit':>6s}{'p99 lateness us':>17s}{'p99 compute us':>16s}{'frames bad':>12s}"
          f"{'peak load %':>13s}{'babble sent':>13s}  trip")
    with tempfile.TemporaryDirectory() as tmp, network_namespace("rigbabble") as ns:
        for rate in (float(r) for r in args.rates.split(",")):
            faults = ["--fault", "babbling_id=16", "--fault", f"babbling_rate_hz={rate:g}"] if rate > 0 else []
            emulator = start_emulator(ns, UDP_CONFIG, *faults)
            try:
                result = run_rig(ns, Path(tmp) / f"babble{rate:g}.mcap", "--quiet", "--duration", args.duration)
            finally:
                out, err = stop(emulator)
            s = result.summary or {}
            trip = "" if result.returncode == 0 else (result.stderr.strip().splitlines() or ["?"])[-1][-90:]
            sent = next((part.split()[0] for part in (out + err).split(", ") if part.endswith(" babbled")), "0")
            print(f"{rate:8.0f}{result.returncode:6d}{s.get('lateness_p99_s', np.nan) * 1e6:17.0f}"
                  f"{s.get('compute_p99_s', np.nan) * 1e6:16.0f}{s.get('frames_bad', -1):12d}"
                  f"{s.get('peak_bus_load', np.nan) * 100:13.1f}{sent:>13s}  {trip}", flush=True)


if __name__ == "__main__":
    main()
