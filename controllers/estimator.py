"""Velocity and acceleration from a quantised position (encoder counts in metres).

Two estimators with one API, `update(t_s, position_m) -> (position, velocity,
acceleration)` and `reset(position_m)`; `position_m=None` (or NaN) marks a
missing or stale sample and only predicts. The first sample after construction
or reset() without a position initialises the position (velocity and
acceleration start at zero).

- TrackingObserver (default): a 3rd-order constant-acceleration observer
  (an alpha-beta-gamma filter) whose error dynamics have a triple discrete pole
  at exp(-bandwidth T); O(1), a few floating-point operations per sample.
- SlidingPolyFit: least-squares quadratic over the last `window` samples,
  evaluated at the newest one (Savitzky-Golay-like); no phase lag on a
  quadratic, noisier, O(window) per sample.
The choice between them and the default bandwidth were made by measurement
(tests/controllers/test_estimator.py, bench/controllers.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

ESTIMATOR_KINDS = ("observer", "polyfit")


@dataclass(frozen=True, slots=True)
class EstimatorParams:
    """kind: observer | polyfit; sample_period_s: nominal T; bandwidth_rad_s (observer); window (polyfit)."""

    kind: str = "observer"
    sample_period_s: float = 1e-3
    bandwidth_rad_s: float = 150.0
    window: int = 31

    def __post_init__(self) -> None:
        if self.kind not in ESTIMATOR_KINDS:
            raise ValueError(f"unknown estimator {self.kind!r}; valid: {', '.join(ESTIMATOR_KINDS)}")
        if not (self.sample_period_s > 0.0 and math.isfinite(self.sample_period_s)):
            raise ValueError(f"sample_period_s must be positive, got {self.sample_period_s}")
        if not (self.bandwidth_rad_s > 0.0 and self.bandwidth_rad_s * self.sample_period_s < 1.0):
            raise ValueError(
                f"bandwidth_rad_s must be in (0, 1/T) = (0, {1.0 / self.sample_period_s:.0f}), got {self.bandwidth_rad_s}")
        if self.window < 4:
            raise ValueError(f"window must be at least 4 samples for a quadratic fit, got {self.window}")


def _taken(position: float | None) -> float | None:
    """The position as a float, or None when there is none (None or NaN: no frame this cycle)."""
    return None if position is None or position != position else float(position)


GAP_PERIODS = 5   # longer without a position: stop extrapolating, restart on the next position


class TrackingObserver:
    """Constant-acceleration observer; gains by Ackermann for a triple pole at exp(-bandwidth T)."""

    def __init__(self, params: EstimatorParams = EstimatorParams()) -> None:
        self.params = params
        self._l1, self._l2, self._l3 = observer_gains(params.sample_period_s, params.bandwidth_rad_s)
        # Beyond a few periods the constant-acceleration prediction is worthless and dangerous:
        # 50 m/s^2 of estimation noise held over a 100 ms stall would claim 5 m/s.
        self._max_gap_s = GAP_PERIODS * params.sample_period_s
        self.reset()

    def reset(self, position_m: float | None = None) -> None:
        position = _taken(position_m)
        self._initialised = position is not None
        self._p = position if position is not None else 0.0
        self._v = 0.0
        self._a = 0.0
        self._t: float | None = None              # both None until the first update after a reset
        self._t_measured: float | None = None     # time and value of the last position taken in
        self._p_measured = self._p

    def update(self, t_s: float, position_m: float | None) -> tuple[float, float, float]:
        position = _taken(position_m)
        if not self._initialised:
            if position is not None:
                self._p = self._p_measured = position
                self._t = self._t_measured = t_s
                self._initialised = True
            return self._p, self._v, self._a
        if self._t is None or self._t_measured is None:   # reset with a position: it counts as measured now
            self._t = self._t_measured = t_s
        dt = t_s - self._t
        if t_s - self._t_measured > self._max_gap_s:
            return self._across_gap(t_s, dt, position, self._t_measured)
        if dt > 0.0:  # predict to t
            self._p += (self._v + 0.5 * self._a * dt) * dt
            self._v += self._a * dt
            self._t = t_s
        if position is not None:
            # A sample from before the estimate's time (it came late): compared with the estimate at
            # its own time, so one period of motion is not read as a position error.
            behind = self._t - t_s
            residual = position - (self._p - (self._v - 0.5 * self._a * behind) * behind)
            self._p += self._l1 * residual
            self._v += self._l2 * residual
            self._a += self._l3 * residual
            if t_s > self._t_measured:
                self._t_measured, self._p_measured = t_s, position
        return self._p, self._v, self._a

    def _across_gap(self, t_s: float, dt: float, position: float | None, t_measured: float) -> tuple[float, float, float]:
        """No position for more than a few periods (a stalled loop or device, lost frames).

        The acceleration is not extrapolated (it is unknown: 0) and the velocity is held; the
        first position after the gap restarts the observer with the mean velocity across it.
        """
        self._a = 0.0
        if dt > 0.0:
            self._p += self._v * dt
            self._t = t_s
        if position is not None:
            self._v = (position - self._p_measured) / (t_s - t_measured)
            self._p = position
            self._t_measured, self._p_measured = t_s, position
        return self._p, self._v, self._a


def observer_gains(sample_period_s: float, bandwidth_rad_s: float) -> tuple[float, float, float]:
    """L of the update-form observer e+ = (I - L H) F e with all poles at exp(-bandwidth T)."""
    t = sample_period_s
    f = np.array([[1.0, t, 0.5 * t * t], [0.0, 1.0, t], [0.0, 0.0, 1.0]])
    c = np.array([[1.0, 0.0, 0.0]]) @ f  # (I - L H) F = F - L (H F)
    pole = math.exp(-bandwidth_rad_s * t)
    identity = np.eye(3)
    phi = (f - pole * identity) @ (f - pole * identity) @ (f - pole * identity)
    observability = np.vstack([c, c @ f, c @ f @ f])
    gains = phi @ np.linalg.solve(observability, np.array([0.0, 0.0, 1.0]))
    return float(gains[0]), float(gains[1]), float(gains[2])


class SlidingPolyFit:
    """Quadratic least-squares fit over the last `window` samples at spacing T, evaluated at the newest."""

    def __init__(self, params: EstimatorParams = EstimatorParams(kind="polyfit")) -> None:
        self.params = params
        n, t = params.window, params.sample_period_s
        ages = -t * np.arange(n - 1, -1, -1, dtype=float)  # oldest ... newest (age 0)
        design = np.vstack([np.ones(n), ages, 0.5 * ages**2]).T
        weights = np.linalg.pinv(design)  # rows: position, velocity, acceleration at age 0
        self._wp = [float(w) for w in weights[0]]
        self._wv = [float(w) for w in weights[1]]
        self._wa = [float(w) for w in weights[2]]
        self.reset()

    def reset(self, position_m: float | None = None) -> None:
        self._samples: list[float] = []
        self._estimate = (0.0, 0.0, 0.0)
        self._t: float | None = None
        position = _taken(position_m)
        if position is not None:
            self._samples = [position] * self.params.window
            self._estimate = (position, 0.0, 0.0)

    def update(self, t_s: float, position_m: float | None) -> tuple[float, float, float]:
        n, period = self.params.window, self.params.sample_period_s
        position = _taken(position_m)
        if not self._samples:
            if position is None:
                return self._estimate
            self._samples = [position] * n
            self._estimate = (position, 0.0, 0.0)
            self._t = t_s
            return self._estimate
        steps = 1 if self._t is None else round((t_s - self._t) / period)
        if steps < 0:   # a sample for an earlier slot (it came late): it replaces that slot's prediction
            if position is not None and -steps < n:
                self._samples[steps - 1] = position
                self._estimate = self._fit()
            return self._estimate
        p, v, a = self._estimate
        for step in range(1, steps):  # fill skipped slots with the prediction
            tau = step * period
            self._push(p + (v + 0.5 * a * tau) * tau)
        if steps > 0:
            tau = steps * period
            self._push(p + (v + 0.5 * a * tau) * tau if position is None else position)
            self._t = t_s if self._t is None else self._t + steps * period
        elif position is not None:  # same slot again: replace the newest value
            self._samples[-1] = position
        self._estimate = self._fit()
        return self._estimate

    def _fit(self) -> tuple[float, float, float]:
        samples = self._samples
        return (
            sum(w * y for w, y in zip(self._wp, samples, strict=True)),
            sum(w * y for w, y in zip(self._wv, samples, strict=True)),
            sum(w * y for w, y in zip(self._wa, samples, strict=True)),
        )

    def _push(self, value: float) -> None:
        del self._samples[0]
        self._samples.append(value)


def build_estimator(params: EstimatorParams = EstimatorParams()) -> TrackingObserver | SlidingPolyFit:
    return TrackingObserver(params) if params.kind == "observer" else SlidingPolyFit(params)
