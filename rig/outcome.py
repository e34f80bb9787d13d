"""What a run returns, whatever ran it: the outcome and its summary (the keys of `rig ... --json`)."""

from __future__ import annotations

import operator
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from logs.record import CycleRecord, Event
from logs.summary import summarize
from rig.config import RigConfig
from rig.loop import LoopResult

_FIELDS = [f.name for f in fields(CycleRecord)]
_ROW = operator.attrgetter(*_FIELDS)      # one C call per record (a getattr per field cost ~15 us each)


@dataclass
class RunOutcome:
    summary: dict[str, Any]
    trip: str | None
    result: LoopResult
    log_path: Path | None


def records_to_columns(records: Sequence[CycleRecord]) -> dict[str, np.ndarray]:
    rows = [_ROW(r) for r in records]
    if not rows:
        return {name: np.zeros(0) for name in _FIELDS}
    table = np.array(rows, dtype=float)
    return {name: table[:, i] for i, name in enumerate(_FIELDS)}


def summarize_run(records: Sequence[CycleRecord], events: Sequence[Event], config: RigConfig) -> dict[str, Any]:
    """The figures of `logs.summary` from the records in memory (a log's reader gives the same)."""
    return summarize(records_to_columns(records), max_spool_m=config.plant.valve.max_spool_m, events=list(events))
