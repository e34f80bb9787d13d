"""Synthetic run data for the log tests: every field gets a distinct, non-default value."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from logs.record import CanFrame, CycleRecord, Event, EventLevel, LoopState, LoopStats

PERIOD_S = 1e-3


def make_record(i: int, rng: np.random.Generator) -> CycleRecord:
    values: dict[str, object] = {}
    for f in dataclasses.fields(CycleRecord):
        if f.type == "float":
            values[f.name] = float(rng.normal())
        elif f.type == "int":
            values[f.name] = int(rng.integers(-(2**40), 2**40))
        elif f.type == "bool":
            values[f.name] = bool(rng.integers(0, 2))
        else:
            raise TypeError(f"synthetic data has no generator for {f.name}: {f.type}")
    values["cycle"] = i
    values["state"] = int(LoopState.RUN)   # a tracking cycle (summaries count only those)
    values["t_s"] = i * PERIOD_S
    if i % 5 == 0:
        values["true_position_m"] = math.nan  # nan must survive too
    return CycleRecord(**values)  # type: ignore[arg-type]


def make_frames(i: int, rng: np.random.Generator) -> list[CanFrame]:
    count = i % 4  # includes cycles without frames
    return [
        CanFrame(
            timestamp_s=i * PERIOD_S + 1e-5 * k,
            arbitration_id=int(rng.integers(0, 0x7FF)) if k % 2 == 0 else int(rng.integers(0, 2**29)),
            data=bytes(rng.integers(0, 256, size=int(rng.integers(0, 9)), dtype=np.uint8)),
            is_extended_id=k % 2 == 1,
            is_error_frame=k == 2,
            is_rx=k != 1,
        )
        for k in range(count)
    ]


def make_events() -> list[Event]:
    return [
        Event(0.0, EventLevel.INFO, "state", "CONFIGURE -> RUN"),
        Event(0.05, EventLevel.WARNING, "overrun", "cycle 50 late by 1.2 ms ünïcode"),
        Event(0.09, EventLevel.ERROR, "trip_following_error", "following error 12 mm > 10 mm"),
    ]


def make_stats(t_s: float, n: int) -> LoopStats:
    return LoopStats(
        t_s=t_s, cycles=n, overruns=1, frames_lost=2, frames_bad=3, lateness_p50_s=1e-5, lateness_p99_s=5e-5,
        lateness_max_s=2e-4, compute_p50_s=3e-5, compute_p99_s=9e-5, bus_load=0.31, extra={"sync_jitter_s": 1e-6, "x": -2.5},
    )


def same_value(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b
