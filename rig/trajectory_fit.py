"""What would fit: for a trajectory refused by the soft limits, the `--set KEY=VALUE` that makes it fit.

A cosine or sine is its offset plus its amplitude times a fixed shape, so the largest amplitude
that fits (about the configured offset), and the offset nearest the configured one that fits the
configured amplitude, follow from the shape's extremes. A point-to-point move never overshoots
its ends: the end (or start) that lies outside goes to the limit. Segments have no single key.
Every value is rounded inwards to 0.1 mm and checked with the same refusal before it is offered.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

from rig.config import RigConfig

STEP_M = 1.0e-4     # values offered to 0.1 mm, rounded inwards


def refusal_hint(config: RigConfig, limits: tuple[float, float]) -> str:
    """One clause naming what fits `limits`: a --set to paste, or plainly that no single key does."""
    lo, hi = limits
    t = config.trajectory
    inside = f"[{lo:g}, {hi:g}]"
    if t.kind in ("cosine", "sine"):
        return _periodic_hint(config, limits, inside)
    if t.kind == "point_to_point":
        outside = {key: value for key, value in (("start_m", t.start_m), ("end_m", t.end_m)) if not lo <= value <= hi}
        sets = {key: _on_grid_within(min(max(value, lo), hi), lo, hi) for key, value in outside.items()}
        if len(sets) == 1:
            return _offer(config, limits, sets, f"the nearest {next(iter(sets)).removesuffix('_m')} that fits: ")
        return _offer(config, limits, sets, f"no single key fixes it (start and end both outside {inside}); together: ")
    return f"no single key fixes it: keep every segment of trajectory.segments inside {inside}"


def _periodic_hint(config: RigConfig, limits: tuple[float, float], inside: str) -> str:
    t = config.trajectory
    low, high = _unit_shape(config)            # theta = offset + amplitude * shape
    offers = [
        _offer(config, limits, {"amplitude_m": _largest_amplitude(t.offset_m, low, high, limits)},
               "the largest amplitude that fits: "),
        _offer(config, limits, {"offset_m": _nearest_offset(t.offset_m, t.amplitude_m, low, high, limits)},
               "the nearest offset that fits: "),
    ]
    offers = [o for o in offers if o]
    if offers:
        return "; or ".join(offers)
    # The offset is outside the limits and the amplitude too large for them: two keys, said plainly.
    centre = _on_grid_within(0.5 * (limits[0] + limits[1]), *limits)
    both = {"offset_m": centre, "amplitude_m": _largest_amplitude(centre, low, high, limits) if centre is not None else None}
    return _offer(config, limits, both, f"no single key fixes it (the offset is outside {inside} and the amplitude "
                  "spans more than the limits); together: ") or f"no single key fixes it: keep the trajectory inside {inside}"


def _unit_shape(config: RigConfig, samples: int = 2001) -> tuple[float, float]:
    """The extremes of the trajectory with amplitude 1 about 0 (a sine shorter than its period reaches less),
    at the samples the loop's refusal looks at."""
    from rig import build

    unit = config.trajectory.model_copy(update={"amplitude_m": 1.0, "offset_m": 0.0})
    shape = build.trajectory(config.model_copy(update={"trajectory": unit}))
    theta = [shape.sample(shape.duration_s * i / (samples - 1)).theta1 for i in range(samples)]
    return min(theta), max(theta)


def _largest_amplitude(offset: float, low: float, high: float, limits: tuple[float, float]) -> float | None:
    lo, hi = limits
    if not lo <= offset <= hi:
        return None
    largest = min((hi - offset) / high if high > 0 else math.inf, (offset - lo) / -low if low < 0 else math.inf)
    return _on_grid_within(largest, 0.0, largest) if math.isfinite(largest) and largest > 0 else None


def _nearest_offset(offset: float, amplitude: float, low: float, high: float,
                    limits: tuple[float, float]) -> float | None:
    first, last = limits[0] - amplitude * low, limits[1] - amplitude * high   # the shape stays inside
    return _on_grid_within(min(max(offset, first), last), first, last) if first <= last else None


def _on_grid_within(value: float, first: float, last: float) -> float | None:
    """The 0.1 mm grid point nearest value within [first, last] (None if the interval holds none)."""
    down, up = math.floor(value / STEP_M + 1e-9) * STEP_M, math.ceil(value / STEP_M - 1e-9) * STEP_M
    for candidate in sorted((down, up), key=lambda c: abs(c - value)):
        if first - 1e-12 <= candidate <= last + 1e-12:
            return round(candidate, 4)
    return None


def _offer(config: RigConfig, limits: tuple[float, float], sets: dict[str, float | None], lead: str) -> str:
    """The --set line for `sets` if the trajectory then passes the loop's own check, else for `sets` one
    grid step further inwards (a value on a limit may land a rounding error outside); "" if neither."""
    if not sets or any(value is None for value in sets.values()):
        return ""
    centre = 0.5 * (limits[0] + limits[1])
    inwards = {key: _one_step_in(key, value, centre) for key, value in sets.items() if value is not None}
    for values in (sets, inwards):
        if not _refused(config, values, limits):
            return lead + " ".join(f"--set trajectory.{key}={value:g}" for key, value in values.items())
    return ""


def _one_step_in(key: str, value: float, centre: float) -> float:
    """An amplitude one step smaller, a position one step nearer the limits' centre."""
    if key == "amplitude_m":
        return round(value - STEP_M, 4)
    return round(value - math.copysign(STEP_M, value - centre), 4) if value != centre else value


def _refused(config: RigConfig, sets: dict[str, Any], limits: tuple[float, float]) -> bool:
    from rig import build
    from rig.safety import SafetySupervisor

    changed = config.model_copy(update={"trajectory": config.trajectory.model_copy(update=sets)})
    supervisor = SafetySupervisor(replace(build.safety_limits(changed), soft_limits_m=limits))
    return supervisor.refuse_trajectory(build.trajectory(changed)) is not None
