"""The Rerun recording has the expected entities, rows and layout; the live view streams; the screenshot is not blank."""

from __future__ import annotations

import re
import subprocess
import time

import numpy as np
import pytest
import rerun as rr

from logs.live import LiveView
from logs.reader import read_run
from logs.record import CycleRecord, Event, EventLevel
from logs.rerun_convert import FIELD_SERIES, rerun_command, save_rrd, screenshot
from logs.sink import Sink
from logs.writer import InProcessLogWriter
from tests.logs.conftest import write_synthetic_log

_CHUNK = re.compile(r"with (\d+) rows .* - (/\S+) - data columns: \[([^\]]*)\]")


def rrd_rows(path) -> dict[tuple[str, str], int]:
    """(entity, component) -> rows, from `rerun rrd print`."""
    out = subprocess.run([*rerun_command(), "rrd", "print", str(path)], capture_output=True, text=True, check=True).stdout
    rows: dict[tuple[str, str], int] = {}
    for count, entity, columns in _CHUNK.findall(out):
        for column in columns.split():
            rows[(entity, column)] = rows.get((entity, column), 0) + int(count)
    return rows


def test_rrd_has_every_series_with_one_row_per_cycle(tmp_path):
    mcap = tmp_path / "run.mcap"
    records, _frames, events, _stats = write_synthetic_log(InProcessLogWriter, mcap, n=400)
    out = save_rrd(mcap, tmp_path / "run.rrd")
    rows = rrd_rows(out)
    for series in FIELD_SERIES.values():
        assert rows.get((f"/{series.entity}", "Scalars:scalars")) == len(records), series.entity
        assert (f"/{series.entity}", "SeriesLines:names") in rows
    assert rows[("/error/position", "Scalars:scalars")] == len(records)
    assert rows[("/events", "TextLog:text")] == len(events)
    assert rows[("/position/events", "Scalars:scalars")] == len(events)
    assert any(entity.startswith("/view/") for entity, _ in rows), "no blueprint in the file"


def test_all_nan_series_are_left_out(tmp_path):
    mcap = tmp_path / "rig.mcap"
    with InProcessLogWriter.open(mcap, "", {}, "v", {}) as writer:
        for i in range(50):
            writer.write_cycle(CycleRecord(cycle=i, t_s=i * 1e-3, theta1_m=0.1, position_m=0.1 + i * 1e-5))
    rows = rrd_rows(save_rrd(mcap, tmp_path / "rig.rrd"))
    assert rows[("/position/measured", "Scalars:scalars")] == 50
    assert ("/position/true", "Scalars:scalars") not in rows  # no truth on a real rig


def test_live_view_batches_into_the_recording(tmp_path):
    rec = rr.RecordingStream("live_test")
    out = tmp_path / "live.rrd"
    rec.save(str(out))
    view = LiveView(recording=rec, flush_period_s=0.02)
    assert isinstance(view, Sink)   # the loop's sinks list takes it as it takes the MCAP writer
    for i in range(300):
        view.write_cycle(CycleRecord(cycle=i, t_s=i * 1e-3, theta1_m=np.sin(i * 1e-3), position_m=0.0, lateness_s=1e-5))
        if i % 100 == 0:
            time.sleep(0.05)  # let the thread flush mid-run
    view.write_event(Event(t_s=0.3, level=EventLevel.ERROR, kind="trip", message="FAULT: e-stop"))
    view.close()
    view.close()
    rec.disconnect()
    rows = rrd_rows(out)
    assert rows[("/position/reference", "Scalars:scalars")] == 300
    assert rows[("/timing/lateness", "Scalars:scalars")] == 300
    assert ("/position/true", "Scalars:scalars") not in rows
    assert rows[("/events", "TextLog:text")] == 1


@pytest.mark.slow
def test_screenshot_is_not_blank(tmp_path):
    mcap = tmp_path / "run.mcap"
    with InProcessLogWriter.open(mcap, "", {}, "v", {}) as writer:
        for i in range(3000):
            t = i * 1e-3
            writer.write_cycle(CycleRecord(cycle=i, t_s=t, theta1_m=0.1 * np.sin(5 * t), position_m=0.1 * np.sin(5 * t - 0.2),
                                           pressure_a_pa=3e5 + 1e5 * np.sin(3 * t), pressure_b_pa=3e5, lateness_s=1e-5 * (i % 7)))
    png = screenshot(mcap, tmp_path / "shot.png")
    from PIL import Image

    pixels = np.asarray(Image.open(png).convert("L"), dtype=np.float64)
    assert pixels.shape[0] > 200 and pixels.shape[1] > 200
    assert pixels.std() > 5.0  # plots, not a uniform window
    assert read_run(mcap).n_cycles == 3000
