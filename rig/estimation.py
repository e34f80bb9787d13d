"""From a cycle's Sample to the State a controller sees.

Two peers: `TruthEstimation` hands the simulated plant's true state through
(the paper's idealised full-state feedback); `SensorEstimation` works from
what real sensors give: encoder position (velocity and acceleration come
from the differentiator of `controllers.estimator`) and chamber pressures
(held over a missing frame; the staleness check trips on long gaps).

A position may answer the previous cycle's SYNC (it arrived after that cycle's
wait). It goes into the differentiator at the time it was sampled, and the
estimate is carried forward to now: fed as if it were now's, a measurement one
period old beside one that is not reads as twice the velocity for a cycle, and
the acceleration (the friction compensation's input) jumps far more.
"""

from __future__ import annotations

import math
from typing import Protocol

from controllers.types import State
from rig.rig_io import Sample


class PositionDifferentiator(Protocol):
    """controllers.estimator's differentiators: position samples in, (x, v, a) out."""

    def reset(self, position_m: float) -> None: ...

    def update(self, t_s: float, position_m: float) -> tuple[float, float, float]: ...


class StateEstimation(Protocol):
    needs_pressures: bool

    def observe(self, t: float, sample: Sample) -> None:
        """Take a sample before tracking starts (warms the filters up)."""
        ...

    def estimate(self, t: float, sample: Sample) -> State: ...


class TruthEstimation:
    needs_pressures = True

    def observe(self, t: float, sample: Sample) -> None:
        pass

    def estimate(self, t: float, sample: Sample) -> State:
        return State(
            sample.true_position_m, sample.true_velocity_mps,
            sample.pressure_a_pa, sample.pressure_b_pa, sample.true_acceleration_mps2,
        )


class SensorEstimation:
    def __init__(self, differentiator: PositionDifferentiator, needs_pressures: bool = True) -> None:
        self.differentiator = differentiator
        self.needs_pressures = needs_pressures
        self._pa = math.nan
        self._pb = math.nan
        self._started = False
        self._t_estimate = -math.inf      # the time the differentiator's estimate refers to

    def observe(self, t: float, sample: Sample) -> None:
        self.estimate(t, sample)

    def estimate(self, t: float, sample: Sample) -> State:
        if sample.fresh_pressure:
            self._pa, self._pb = sample.pressure_a_pa, sample.pressure_b_pa
        position = sample.position_m if sample.fresh_position else math.nan
        if not self._started and not math.isnan(position):
            self.differentiator.reset(position)
            self._started = True
        t_sampled = t - sample.position_lag_s if not math.isnan(position) else t
        x1, x2, a = self.differentiator.update(t_sampled, position)
        self._t_estimate = max(self._t_estimate, t_sampled)
        ahead = t - self._t_estimate           # at most one period: carried forward at constant acceleration
        if ahead > 0.0:
            x1, x2 = x1 + (x2 + 0.5 * a * ahead) * ahead, x2 + a * ahead
        return State(x1, x2, self._pa, self._pb, a)
