"""A run log as a Rerun recording with a ready layout; the viewer and headless screenshots.

Everything goes in column-wise (rr.send_columns), one call per series, so a
60 s run at 1 kHz converts in well under the 3 s budget (bench/log_writer.py).
Timelines: `time` (the loop's t_s as a duration) and `cycle` (sequence).
Any viewer started here binds 127.0.0.1 (Rerun binds 0.0.0.0 unless told).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from logs.reader import Run, read_run
from logs.record import EventLevel

APPLICATION_ID = "pneumatic_hil_rig"
TIME = "time"
CYCLE = "cycle"
LOCALHOST = "127.0.0.1"


@dataclass(frozen=True, slots=True)
class Series:
    entity: str
    label: str
    color: tuple[int, int, int]


_REF = (120, 120, 120)
_MEAS = (31, 119, 180)
_TRUE = (44, 160, 44)
_OTHER = (214, 39, 40)
_FOURTH = (255, 127, 14)
_FIFTH = (148, 103, 189)

# CycleRecord field -> where it is drawn. Series whose values are all nan are skipped.
FIELD_SERIES: dict[str, Series] = {
    "theta1_m": Series("position/reference", "reference theta1 [m]", _REF),
    "position_m": Series("position/measured", "measured [m]", _MEAS),
    "true_position_m": Series("position/true", "true (simulation) [m]", _TRUE),
    "pressure_a_pa": Series("pressure/a", "chamber A [Pa]", _MEAS),
    "pressure_b_pa": Series("pressure/b", "chamber B [Pa]", _OTHER),
    "pressure_supply_pa": Series("pressure/supply", "supply [Pa]", _REF),
    "command_a_m": Series("valve/command_a", "command A [m]", _REF),
    "sent_a_m": Series("valve/sent_a", "sent A [m]", _MEAS),
    "spool_actual_a_m": Series("valve/actual_a", "actual A [m]", _TRUE),
    "command_b_m": Series("valve/command_b", "command B [m]", _FIFTH),
    "sent_b_m": Series("valve/sent_b", "sent B [m]", _OTHER),
    "spool_actual_b_m": Series("valve/actual_b", "actual B [m]", _FOURTH),
    "theta2_mps": Series("velocity/reference", "reference theta2 [m/s]", _REF),
    "velocity_mps": Series("velocity/estimate", "estimate [m/s]", _MEAS),
    "true_velocity_mps": Series("velocity/true", "true (simulation) [m/s]", _TRUE),
    "theta3_mps2": Series("acceleration/reference", "reference theta3 [m/s^2]", _REF),
    "acceleration_mps2": Series("acceleration/estimate", "estimate [m/s^2]", _MEAS),
    "lateness_s": Series("timing/lateness", "lateness [s]", _OTHER),
    "compute_s": Series("timing/compute", "compute [s]", _MEAS),
    "io_out_s": Series("timing/io_out", "of which sending I/O [s]", _REF),
}
ERROR_SERIES = Series("error/position", "position - theta1 [m]", _OTHER)
EVENT_MARKERS = Series("position/events", "events", (0, 0, 0))
EVENTS_ENTITY = "events"

_LEVEL_TEXT = {EventLevel.INFO: rr.TextLogLevel.INFO, EventLevel.WARNING: rr.TextLogLevel.WARN, EventLevel.ERROR: rr.TextLogLevel.ERROR}


def blueprint() -> rrb.Blueprint:
    """Left: tracking (position, error, velocity, acceleration); right: pneumatics, valve, timing, events."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/position", name="Position vs reference"),
                rrb.TimeSeriesView(origin="/error", name="Tracking error"),
                rrb.TimeSeriesView(origin="/velocity", name="Velocity"),
                rrb.TimeSeriesView(origin="/acceleration", name="Acceleration"),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/pressure", name="Chamber pressures"),
                rrb.TimeSeriesView(origin="/valve", name="Valve: command, sent, actual"),
                rrb.TimeSeriesView(origin="/timing", name="Loop lateness and compute"),
                rrb.TextLogView(origin="/events", name="Events"),
            ),
        ),
        collapse_panels=True,
    )


def _style(rec: rr.RecordingStream, series: Series, points: bool = False) -> None:
    archetype = rr.SeriesPoints(names=series.label, colors=[series.color], marker_sizes=[4.0]) if points else (
        rr.SeriesLines(names=series.label, colors=[series.color], widths=[1.0])
    )
    rr.log(series.entity, archetype, static=True, recording=rec)


def _send(rec: rr.RecordingStream, series: Series, indexes: list, values: np.ndarray, points: bool = False) -> None:
    _style(rec, series, points)
    rr.send_columns(series.entity, indexes=indexes, columns=rr.Scalars.columns(scalars=values), recording=rec)


def _preferred_position(cycles: dict[str, np.ndarray]) -> np.ndarray:
    truth = cycles.get("true_position_m")
    measured = cycles["position_m"]
    return measured if truth is None else np.where(np.isnan(truth), measured, truth)


def to_recording(run: Run, application_id: str = APPLICATION_ID, recording: rr.RecordingStream | None = None) -> rr.RecordingStream:
    """Log the run into `recording` (a new buffered one by default) and return it."""
    rec = recording or rr.RecordingStream(application_id, recording_id=Path(run.path).stem)
    cycles = run.cycles
    t_s = cycles["t_s"]
    indexes = [rr.TimeColumn(TIME, duration=t_s), rr.TimeColumn(CYCLE, sequence=cycles["cycle"])]
    for name, series in FIELD_SERIES.items():
        values = cycles.get(name)
        if values is not None and values.size and not np.all(np.isnan(values)):
            _send(rec, series, indexes, values.astype(np.float64, copy=False))
    if "theta1_m" in cycles and "position_m" in cycles and t_s.size:
        _send(rec, ERROR_SERIES, indexes, _preferred_position(cycles) - cycles["theta1_m"])
    _log_events(rec, run)
    rr.log("", rr.TextDocument(_description(run), media_type="text/markdown"), static=True, recording=rec)
    return rec


def _log_events(rec: rr.RecordingStream, run: Run) -> None:
    if not run.events:
        return
    times = np.array([e.t_s for e in run.events], dtype=np.float64)
    texts = [f"{e.kind}: {e.message}" for e in run.events]
    levels = [_LEVEL_TEXT.get(e.level, rr.TextLogLevel.INFO) for e in run.events]
    rr.send_columns(
        EVENTS_ENTITY,
        indexes=[rr.TimeColumn(TIME, duration=times)],
        columns=rr.TextLog.columns(text=texts, level=levels),
        recording=rec,
    )
    t_s = run.cycles["t_s"]
    if t_s.size:  # a marker on the position plot at each event
        position = _preferred_position(run.cycles)
        at = np.clip(np.searchsorted(t_s, times), 0, t_s.size - 1)
        _send(rec, EVENT_MARKERS, [rr.TimeColumn(TIME, duration=times)], position[at], points=True)


def _description(run: Run) -> str:
    status = "complete" if run.complete else (run.read_error or "cut short (no footer)")
    return (
        f"# Run {Path(run.path).name}\n\nsoftware {run.version or '?'}, {run.n_cycles} cycles, {status}\n\n"
        f"## Config\n\n```yaml\n{run.config_yaml}\n```\n"
    )


def save_rrd(path_mcap: str | os.PathLike, out_rrd: str | os.PathLike, application_id: str = APPLICATION_ID,
             run: Run | None = None) -> Path:
    """Convert a run log (or the Run already read from it) to an .rrd file that opens with the layout above."""
    run = run if run is not None else read_run(path_mcap)
    rec = rr.RecordingStream(application_id, recording_id=Path(run.path).stem)
    rec.save(os.fspath(out_rrd), default_blueprint=blueprint())
    to_recording(run, application_id, rec)
    rec.flush()
    rec.disconnect()
    return Path(out_rrd)


def rerun_command() -> list[str]:
    """The Rerun viewer of this environment (the rerun-sdk wheel ships it)."""
    exe = Path(sys.executable).with_name("rerun")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("rerun")
    return [found] if found else [sys.executable, "-m", "rerun"]


def open_viewer(path_mcap: str | os.PathLike) -> subprocess.Popen:
    """Convert to a temporary .rrd and open it in a native viewer bound to 127.0.0.1."""
    out = Path(tempfile.mkdtemp(prefix="rig-review-")) / (Path(path_mcap).stem + ".rrd")
    save_rrd(path_mcap, out)
    return subprocess.Popen([*rerun_command(), "--bind", LOCALHOST, "--port", "auto", str(out)])


def screenshot(
    path_mcap: str | os.PathLike,
    out_png: str | os.PathLike,
    size: tuple[int, int] = (1600, 1000),
    timeout_s: float = 120.0,
) -> Path:
    """Render the run headless to a PNG: Xvfb + the viewer's --screenshot-to.

    Needs `xvfb` and, without a GPU, `mesa-vulkan-drivers` (lavapipe, a
    software Vulkan renderer).
    """
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        raise ValueError("screenshot needs Xvfb: apt-get install -y xvfb mesa-vulkan-drivers")
    out_png = Path(out_png).resolve()
    with tempfile.TemporaryDirectory(prefix="rig-shot-") as tmp:
        rrd = Path(tmp) / "run.rrd"
        save_rrd(path_mcap, rrd)
        display = _free_display()
        server = subprocess.Popen(
            [xvfb, display, "-screen", "0", f"{size[0]}x{size[1]}x24", "-nolisten", "tcp"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        try:
            _wait_for_display(display, server)
            env = dict(os.environ, DISPLAY=display, XDG_RUNTIME_DIR=tmp)
            env.pop("WAYLAND_DISPLAY", None)  # force X11 on the virtual display
            cmd = [
                *rerun_command(), "--bind", LOCALHOST, "--port", "auto",
                "--window-size", f"{size[0]}x{size[1]}", "--screenshot-to", str(out_png), str(rrd),
            ]
            result = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s)
        finally:
            server.terminate()
            server.wait(timeout=10)
    if not out_png.exists():
        tail = (result.stderr or result.stdout).strip().splitlines()[-5:]
        raise RuntimeError(f"rerun viewer wrote no screenshot (exit {result.returncode}): {' | '.join(tail)}")
    return out_png


def _free_display() -> str:
    for number in range(99, 200):
        if not Path(f"/tmp/.X11-unix/X{number}").exists() and not Path(f"/tmp/.X{number}-lock").exists():
            return f":{number}"
    raise RuntimeError("no free X display number between :99 and :199")


def _wait_for_display(display: str, server: subprocess.Popen, timeout_s: float = 10.0) -> None:
    socket_path = Path(f"/tmp/.X11-unix/X{display[1:]}")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if socket_path.exists():
            return
        if server.poll() is not None:
            raise RuntimeError(f"Xvfb {display} exited with code {server.returncode}")
        time.sleep(0.05)
    raise RuntimeError(f"Xvfb {display} did not start within {timeout_s:.0f} s")
