"""A stand-in for the rig loop in its own process: `python -m tests.logs.rig_stub PATH`.

Writes a cycle every millisecond with LogWriter, prints `ready <writer pid>`
after 300 cycles and, like the rig, closes the log on SIGINT/SIGTERM.
"""

from __future__ import annotations

import signal
import sys
import time

import numpy as np

from logs.writer import LogWriter
from tests.logs.synthetic import make_frames, make_record


class Stop(Exception):
    pass


def _stop(signum, frame):
    raise Stop


def main(path: str) -> int:
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    rng = np.random.default_rng(0)
    writer = LogWriter.open(path, "a: 1\n", {}, "stub", {}, flush_interval_s=0.2)
    try:
        deadline = time.monotonic()
        for i in range(10**9):
            writer.write_cycle(make_record(i, rng), make_frames(i, rng))
            if i == 300:
                print(f"ready {writer.pid}", flush=True)
            deadline += 1e-3
            time.sleep(max(0.0, deadline - time.monotonic()))
    except Stop:
        pass
    finally:
        writer.close()
    print(f"closed {writer.failed}", flush=True)
    return 0 if writer.failed is None else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
