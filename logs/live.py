"""Live view for `rig run --rerun`: a sink (`logs.sink.Sink`) the loop appends to, a thread sends columns.

`write_cycle` only appends a tuple of the record's plotted fields to a list (a
few hundred nanoseconds); a daemon thread swaps the list out every ~100 ms and
sends each series with rr.send_columns, so the Rerun SDK's cost stays out of
the loop's cycle. The viewer (spawned here, or one already running) binds
127.0.0.1 only.
"""

from __future__ import annotations

import operator
import socket
import subprocess
import threading
import time
from collections.abc import Sequence

import numpy as np
import rerun as rr

from logs.record import CanFrame, CycleRecord, Event, LoopStats
from logs.rerun_convert import (
    _LEVEL_TEXT,
    APPLICATION_ID,
    CYCLE,
    FIELD_SERIES,
    LOCALHOST,
    TIME,
    blueprint,
    rerun_command,
)

FLUSH_PERIOD_S = 0.1
_FIELDS = ("t_s", "cycle", *FIELD_SERIES)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind((LOCALHOST, 0))
        return int(s.getsockname()[1])


def _wait_for_port(port: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((LOCALHOST, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"rerun viewer did not listen on {LOCALHOST}:{port} within {timeout_s:.0f} s")


class LiveView:
    """Streams cycles to a Rerun viewer while the loop runs."""

    def __init__(
        self,
        port: int | None = None,
        spawn: bool = True,
        application_id: str = APPLICATION_ID,
        recording: rr.RecordingStream | None = None,
        flush_period_s: float = FLUSH_PERIOD_S,
    ) -> None:
        """spawn=True starts a viewer on 127.0.0.1:port (a free port if None); spawn=False connects
        to one already listening there (port 9876 if None); `recording` overrides both (tests, files)."""
        self.viewer: subprocess.Popen | None = None
        if recording is None:
            recording = rr.RecordingStream(application_id)
            port = port or (_free_port() if spawn else 9876)
            if spawn:
                self.viewer = subprocess.Popen([*rerun_command(), "--bind", LOCALHOST, "--port", str(port)])
                _wait_for_port(port, 20.0)
            recording.connect_grpc(f"rerun+http://{LOCALHOST}:{port}/proxy", default_blueprint=blueprint())
        self.recording = recording
        self._rows: list[tuple] = []
        self._events: list[Event] = []
        self._values = operator.attrgetter(*_FIELDS)
        self._period = flush_period_s
        self._styled: set[str] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rerun-live", daemon=True)
        self._thread.start()

    # -- logs.sink.Sink: the loop's calls only append (the thread sends)
    @property
    def failed(self) -> str | None:
        return None   # a viewer gone away costs the view, never the run

    def write_cycle(self, record: CycleRecord, frames: Sequence[CanFrame] = ()) -> None:
        self._rows.append(self._values(record))

    def write_event(self, event: Event) -> None:
        self._events.append(event)

    def write_stats(self, stats: LoopStats) -> None:
        pass   # the plotted series carry what the statistics summarise

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            self.flush()

    def flush(self) -> None:
        """Send what has accumulated (called by the thread; callable directly)."""
        rows, self._rows = self._rows, []
        events, self._events = self._events, []
        if rows:
            self._send_rows(rows)
        if events:
            rr.send_columns(
                "events",
                indexes=[rr.TimeColumn(TIME, duration=[e.t_s for e in events])],
                columns=rr.TextLog.columns(
                    text=[f"{e.kind}: {e.message}" for e in events],
                    level=[_LEVEL_TEXT.get(e.level, rr.TextLogLevel.INFO) for e in events],
                ),
                recording=self.recording,
            )

    def _send_rows(self, rows: list[tuple]) -> None:
        table = np.array(rows, dtype=np.float64)
        indexes = [rr.TimeColumn(TIME, duration=table[:, 0]), rr.TimeColumn(CYCLE, sequence=table[:, 1].astype(np.int64))]
        for column, (_name, series) in enumerate(FIELD_SERIES.items(), start=2):
            values = table[:, column]
            if np.all(np.isnan(values)):
                continue
            if series.entity not in self._styled:
                rr.log(series.entity, rr.SeriesLines(names=series.label, colors=[series.color]), static=True, recording=self.recording)
                self._styled.add(series.entity)
            rr.send_columns(series.entity, indexes=indexes, columns=rr.Scalars.columns(scalars=values), recording=self.recording)

    def close(self) -> None:
        """Stop the thread, send the rest; leaves a spawned viewer open for the user."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.flush()
        self.recording.flush()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
