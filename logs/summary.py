"""The figures of a run, shared by `rig simulate --json`, `rig run --json` and `rig report`.

Every key is always present; a figure that cannot be computed (no cycles, no
truth, no bus-load statistics) is None, so the JSON stays valid.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np

from logs.record import Event, LoopState, LoopStats

# A cylinder counts as stuck while it moves slower than this although the
# reference asks for more than this (stick-slip, a valve dead band, friction).
STUCK_SPEED_MPS = 1e-3
# |sent| at or above this fraction of the maximum spool travel counts as saturated.
SATURATION_FRACTION = 0.999

SUMMARY_KEYS = (
    "cycles",
    "simulated_s",
    "max_abs_error_m",
    "rms_error_m",
    "max_abs_velocity_error_mps",
    "stuck_time_s",
    "valve_saturated_fraction",
    "lateness_p50_s",
    "lateness_p99_s",
    "lateness_p999_s",
    "lateness_max_s",
    "compute_p50_s",
    "compute_p99_s",
    "overruns",
    "slots_skipped",
    "frames_lost",
    "bus_load",
    "approach",
    "trips",
)


def _column(cycles: Mapping[str, np.ndarray], name: str, n: int) -> np.ndarray:
    if name in cycles:
        return np.asarray(cycles[name], dtype=np.float64)
    return np.full(n, np.nan)


def _prefer_truth(truth: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """Per cycle: the plant's true value where known (simulation), else the measured one."""
    return np.where(np.isnan(truth), measured, truth)


def _finite_or_none(value: float) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def _nan_stat(values: np.ndarray, fn) -> float | None:
    finite = values[np.isfinite(values)]
    return _finite_or_none(fn(finite)) if finite.size else None


def _slots_skipped(cycles: Mapping[str, np.ndarray]) -> int:
    """Cycle numbers the loop left out after late wake-ups (it skips to the current slot, never bursts)."""
    numbers = np.asarray(cycles.get("cycle", ()), dtype=np.int64)
    return int(np.sum(np.clip(np.diff(numbers) - 1, 0, None))) if numbers.size > 1 else 0


def _cycle_durations(t_s: np.ndarray) -> np.ndarray:
    """Time each cycle stands for: the step to the next cycle, the last one gets the median step."""
    if t_s.size < 2:
        return np.zeros_like(t_s)
    steps = np.diff(t_s)
    return np.append(steps, np.median(steps))


def summarize(
    cycles: Mapping[str, np.ndarray],
    max_spool_m: float | None,
    events: Iterable[Event] = (),
    stats: Iterable[LoopStats] = (),
) -> dict:
    """The run's figures from its per-cycle columns (e.g. Run.cycles), events and loop statistics.

    error = position - theta1 with the true position where not nan, else the
    measured one (velocity likewise); `stuck_time_s` sums the cycle durations
    where |velocity| < 1 mm/s while |theta2| > 1 mm/s; `valve_saturated_fraction`
    counts cycles with max(|sent_a|, |sent_b|) >= 0.999 max_spool_m (None when
    max_spool_m is unknown).
    """
    if "t_s" not in cycles:
        raise ValueError("summarize needs the per-cycle column 't_s'")
    approach = _approach(cycles)
    if "state" in cycles:
        # Only tracking cycles count: neither the approach nor the closing record with the safe command.
        tracking = np.asarray(cycles["state"]) == int(LoopState.RUN)
        if not tracking.all():
            cycles = {name: np.asarray(column)[tracking] for name, column in cycles.items()}
    t_s = np.asarray(cycles["t_s"], dtype=np.float64)
    n = int(t_s.size)
    col = lambda name: _column(cycles, name, n)  # noqa: E731

    position = _prefer_truth(col("true_position_m"), col("position_m"))
    velocity = _prefer_truth(col("true_velocity_mps"), col("velocity_mps"))
    error = position - col("theta1_m")
    velocity_error = velocity - col("theta2_mps")

    stuck = (np.abs(velocity) < STUCK_SPEED_MPS) & (np.abs(col("theta2_mps")) > STUCK_SPEED_MPS)
    stuck_time = float(np.sum(_cycle_durations(t_s)[stuck])) if n else 0.0

    saturated: float | None = None
    if max_spool_m is not None and max_spool_m > 0 and n:
        sent = np.fmax(np.abs(col("sent_a_m")), np.abs(col("sent_b_m")))  # fmax ignores a nan valve
        saturated = float(np.mean(sent >= SATURATION_FRACTION * max_spool_m))

    lateness = col("lateness_s")
    compute = col("compute_s")
    bus_loads = np.array([s.bus_load for s in stats], dtype=np.float64)
    trips = [e.message or e.kind for e in events if e.kind.startswith("trip")]

    return {
        "cycles": n,
        "simulated_s": float(t_s.max() - t_s.min()) if n else 0.0,
        "max_abs_error_m": _nan_stat(np.abs(error), np.max),
        "rms_error_m": _nan_stat(error, lambda e: math.sqrt(float(np.mean(e * e)))),
        "max_abs_velocity_error_mps": _nan_stat(np.abs(velocity_error), np.max),
        "stuck_time_s": stuck_time,
        "valve_saturated_fraction": saturated,
        "lateness_p50_s": _nan_stat(lateness, lambda v: np.percentile(v, 50)),
        "lateness_p99_s": _nan_stat(lateness, lambda v: np.percentile(v, 99)),
        "lateness_p999_s": _nan_stat(lateness, lambda v: np.percentile(v, 99.9)),
        "lateness_max_s": _nan_stat(lateness, np.max),
        "compute_p50_s": _nan_stat(compute, lambda v: np.percentile(v, 50)),
        "compute_p99_s": _nan_stat(compute, lambda v: np.percentile(v, 99)),
        "overruns": int(np.sum(np.asarray(cycles["overrun"], dtype=bool))) if "overrun" in cycles else 0,
        "slots_skipped": _slots_skipped(cycles),
        "frames_lost": int(np.sum(np.asarray(cycles["frames_missing"]))) if "frames_missing" in cycles else 0,
        "bus_load": _nan_stat(bus_loads, np.mean),
        "approach": approach,
        "trips": trips,
    }


def _approach(cycles: Mapping[str, np.ndarray]) -> dict | None:
    """The move to the trajectory's start before tracking (None: tracking started where the piston was).

    from_m: where the piston was measured at arming (the move's first reference); to_m: the reference
    where the approach ended, the trajectory's start unless a trip cut the approach short.
    """
    if "state" not in cycles:
        return None
    moving = np.asarray(cycles["state"]) == int(LoopState.APPROACH)
    if not moving.any():
        return None
    n = int(moving.sum())
    t_s = np.asarray(cycles["t_s"], dtype=np.float64)[moving]
    theta = _column(cycles, "theta1_m", moving.size)[moving]
    position = _prefer_truth(_column(cycles, "true_position_m", moving.size)[moving],
                             _column(cycles, "position_m", moving.size)[moving])
    step = float(np.median(np.diff(t_s))) if n > 1 else 0.0
    return {
        "cycles": n,
        "duration_s": float(t_s.max() - t_s.min()) + step,
        "from_m": _finite_or_none(float(theta[0])),           # the approach starts at the measured position
        "to_m": _finite_or_none(float(theta[-1])),
        "max_abs_error_m": _nan_stat(np.abs(position - theta), np.max),
    }


# key -> (label, scale, unit); keys not listed print as they are
_DISPLAY = {
    "max_abs_error_m": ("max |position error|", 1e3, "mm"),
    "rms_error_m": ("rms position error", 1e3, "mm"),
    "max_abs_velocity_error_mps": ("max |velocity error|", 1e3, "mm/s"),
    "stuck_time_s": ("stuck time", 1.0, "s"),
    "valve_saturated_fraction": ("valve saturated", 100.0, "%"),
    "simulated_s": ("run length (t_s span)", 1.0, "s"),
    "wall_s": ("wall time", 1.0, "s"),
    "lateness_p50_s": ("lateness p50", 1e6, "us"),
    "lateness_p99_s": ("lateness p99", 1e6, "us"),
    "lateness_p999_s": ("lateness p99.9", 1e6, "us"),
    "lateness_max_s": ("lateness max", 1e6, "us"),
    "compute_p50_s": ("compute p50", 1e6, "us"),
    "compute_p99_s": ("compute p99", 1e6, "us"),
    "bus_load": ("bus load (mean)", 100.0, "%"),
    "peak_bus_load": ("bus load (peak of 0.1 s)", 100.0, "%"),
    "cpu_stolen": ("CPU stolen (VM hypervisor)", 100.0, "%"),
}


def _format_value(key: str, value: object) -> tuple[str, str, str]:
    label, scale, unit = _DISPLAY.get(key, (key.replace("_", " "), 1.0, ""))
    if value is None:
        return label, "none" if key == "approach" else "n/a", ""
    if isinstance(value, bool) or isinstance(value, str):
        return label, str(value), unit
    if isinstance(value, int):
        return label, f"{value:d}", unit
    if isinstance(value, float):
        return label, f"{value * scale:.4g}", unit
    if isinstance(value, (list, tuple)):
        return label, "; ".join(map(str, value)) if value else "none", unit
    if isinstance(value, Mapping):   # e.g. what the real-time options were granted
        return label, ", ".join(f"{k.replace('_', ' ')} {_granted(v)}" for k, v in value.items()), unit
    return label, str(value), unit


def _granted(value: object) -> str:
    if value is None:
        return "not asked"
    if isinstance(value, bool):
        return "yes" if value else "REFUSED"
    return str(value)


def _rows(key: str, value: object) -> list[tuple[str, str, str]]:
    """One row per figure; a mapping that says what was asked and what was granted gets a row for each."""
    if key == "approach" and isinstance(value, Mapping):
        return [("approach", _describe_approach(value), "")]
    if isinstance(value, Mapping) and "asked" in value and "granted" in value:
        label = _DISPLAY.get(key, (key.replace("_", " "),))[0]
        return [(f"{label} asked", str(value["asked"]), ""), (f"{label} granted", str(value["granted"]), "")]
    return [_format_value(key, value)]


def _describe_approach(approach: Mapping[str, object]) -> str:
    def mm(key: str) -> str:
        value = approach.get(key)
        return f"{value:+.4f} m" if isinstance(value, float) else "?"

    error = approach.get("max_abs_error_m")
    error_text = f", max |error| {error * 1e3:.2f} mm" if isinstance(error, float) else ""
    return f"from {mm('from_m')} to {mm('to_m')} in {approach.get('duration_s', 0.0):.2f} s{error_text}"


def format_summary(summary: Mapping[str, object]) -> str:
    """A readable aligned table, known figures first in a fixed order, the rest after."""
    keys = [k for k in SUMMARY_KEYS if k in summary] + [k for k in summary if k not in SUMMARY_KEYS]
    rows = [row for k in keys for row in _rows(k, summary[k])]
    width = max((len(r[0]) for r in rows), default=0)
    value_width = max((len(r[1]) for r in rows if len(r[1]) < 24), default=0)
    return "\n".join(f"{label:<{width}}  {value:>{value_width}} {unit}".rstrip() for label, value, unit in rows)
