from __future__ import annotations

import numpy as np
import pytest

from logs.writer import InProcessLogWriter, LogWriter
from tests.logs.synthetic import make_events, make_frames, make_record, make_stats

CONFIG_YAML = "rig:\n  name: test bench\nvalve:\n  max_spool_m: 0.001\n"
CALIBRATION = {"encoder_offset_m": 0.0123, "valve": {"dead_band_m": 2e-5}}
VERSION = "0.1.0-test"
METADATA = {"mode": "test", "controller": "law16"}


@pytest.fixture(params=[LogWriter, InProcessLogWriter], ids=["process", "in_process"])
def writer_class(request):
    return request.param


def write_synthetic_log(writer_class, path, n=300, seed=0):
    """Write n cycles (with frames), the events and two stats; return what was written."""
    rng = np.random.default_rng(seed)
    records, frames = [], []
    with writer_class.open(path, CONFIG_YAML, CALIBRATION, VERSION, METADATA, chunk_size=16 * 1024) as writer:
        for i in range(n):
            record, cycle_frames = make_record(i, rng), make_frames(i, rng)
            writer.write_cycle(record, cycle_frames)
            records.append(record)
            frames.append(cycle_frames)
        for event in make_events():
            writer.write_event(event)
        stats = [make_stats(0.1, 100), make_stats(n * 1e-3, n)]
        for s in stats:
            writer.write_stats(s)
    assert writer.failed is None
    return records, frames, make_events(), stats
