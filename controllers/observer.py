"""A force observer: velocity, acceleration and the lumped friction force from position + pressures.

The rig measures two things a model can use: the encoder position x1 and the
pneumatic force F = Aa x3 - Ab x4 (from the chamber pressures). Newton's law

    M x1'' = F - Kf x1' - d

leaves one unknown, the lumped force d (static/Coulomb friction, a load, the
model's mass error times the acceleration). The observer integrates this
model with the measured F as a known input and corrects it with the position
residual; d is a random walk in the model, so the observer estimates it from
what the position does not do. Nothing is differentiated: the velocity and the
acceleration come out of the model, with the encoder's quantisation filtered
by the observer poles.

State s = (x1, x2, d); discrete, sample-and-hold F over the period T:

    s+ = Phi s + Gamma F,   y = x1
    predict s <- Phi s + Gamma F;  correct s <- s + L (y - x1^)

L places the error dynamics (I - L H) Phi at a triple pole exp(-bandwidth T)
(Ackermann, as for the kinematic estimator). The bandwidth is derived by the
caller (`observer_bandwidth`): a multiple of the tracking bandwidth, capped by
the sample rate, so the observer is faster than the loop it serves.

`coulomb`: a structured variant (design B): d = Fc^ sign(v^) + r, with r the
random walk and Fc^ the Coulomb level, adapted while sliding (r drifts into
Fc^ at the rate `adapt_rate`) and kept across stops, so that at a velocity
reversal or a breakaway the sign flips at once instead of waiting for r.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .types import CylinderParams

OBSERVER_MODELS = ("lumped", "coulomb")
GAP_PERIODS = 5          # longer without a position: restart (as the kinematic estimator does)
BANDWIDTH_RATIO = 8.0    # observer bandwidth / tracking bandwidth (the usual 5-10x separation)
MAX_POLE_T = 0.35        # cap bandwidth T: beyond, a 1 kHz observer follows the quantisation


@dataclass(frozen=True, slots=True)
class ForceObserverParams:
    """sample_period_s: nominal T; bandwidth_rad_s: triple observer pole; model: lumped | coulomb.

    sliding_velocity_mps: |v^| above which the coulomb model counts the piston as sliding
    (there it takes sign(v^)); adapt_rate_per_s: how fast r moves into Fc^ while sliding.
    """

    sample_period_s: float = 1e-3
    bandwidth_rad_s: float = 120.0
    model: str = "coulomb"
    sliding_velocity_mps: float = 5e-3
    adapt_rate_per_s: float = 5.0
    breakaway_motion_m: float = 3e-6     # encoder motion that ends "stuck" (a few counts)
    stuck_dwell_s: float = 5e-3          # encoder still this long: stuck
    static_n: float = 0.0        # the model's static friction: the prior of d^ for a piston at rest
    coulomb_n: float = 0.0       # the model's Coulomb friction: the prior of Fc^ (coulomb model)

    def __post_init__(self) -> None:
        if self.model not in OBSERVER_MODELS:
            raise ValueError(f"unknown observer model {self.model!r}; valid: {', '.join(OBSERVER_MODELS)}")
        if not (self.sample_period_s > 0.0 and math.isfinite(self.sample_period_s)):
            raise ValueError(f"sample_period_s must be positive, got {self.sample_period_s}")
        if not (self.bandwidth_rad_s > 0.0 and self.bandwidth_rad_s * self.sample_period_s < 1.0):
            raise ValueError(f"bandwidth_rad_s must be in (0, 1/T) = (0, {1.0 / self.sample_period_s:.0f}), "
                             f"got {self.bandwidth_rad_s}")
        for name in ("sliding_velocity_mps", "adapt_rate_per_s", "static_n", "coulomb_n", "breakaway_motion_m",
                     "stuck_dwell_s"):
            value = getattr(self, name)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")


def observer_bandwidth(tracking_poles: tuple[complex | float, ...], sample_period_s: float,
                       ratio: float = BANDWIDTH_RATIO) -> float:
    """ratio x the fastest tracking pole, capped at MAX_POLE_T / T (rad/s)."""
    fastest = max(abs(complex(p)) for p in tracking_poles)
    return min(ratio * fastest, MAX_POLE_T / sample_period_s)


def transition(cylinder: CylinderParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, Gamma) of M x'' = F - Kf x' - d over dt with F and d held (exact)."""
    rate = cylinder.viscous_nspm / cylinder.mass_kg
    inv_m = 1.0 / cylinder.mass_kg
    if rate * dt < 1e-9:
        e_v, e_x = dt, 0.5 * dt * dt                  # integral of exp(-rate s) and its double
    else:
        decay = math.exp(-rate * dt)
        e_v = (1.0 - decay) / rate
        e_x = (dt - e_v) / rate
    phi = np.array([[1.0, e_v, -e_x * inv_m], [0.0, 1.0 - rate * e_v, -e_v * inv_m], [0.0, 0.0, 1.0]])
    gamma = np.array([e_x * inv_m, e_v * inv_m, 0.0])
    return phi, gamma


def placement_gains(phi: np.ndarray, pole: float) -> np.ndarray:
    """L with every eigenvalue of (I - L H) Phi at `pole`, H = (1, 0, 0) (Ackermann)."""
    n = phi.shape[0]
    c = np.eye(1, n) @ phi                      # (I - L H) Phi = Phi - L (H Phi)
    observability = np.vstack([c @ np.linalg.matrix_power(phi, i) for i in range(n)])
    shifted = np.linalg.matrix_power(phi - pole * np.eye(n), n)
    return shifted @ np.linalg.solve(observability, np.eye(n)[:, -1])


class ForceObserver:
    """update(t, x1, x3, x4) -> (x1^, v^, a^, d^); d^ in N, positive when it opposes +x motion."""

    def __init__(self, cylinder: CylinderParams, params: ForceObserverParams = ForceObserverParams()) -> None:
        self.params = params
        self._aa, self._ab = cylinder.area_a_m2, cylinder.area_b_m2
        self._inv_m = 1.0 / cylinder.mass_kg
        self._rate = cylinder.viscous_nspm / cylinder.mass_kg
        self._cylinder = cylinder
        self._period = params.sample_period_s
        phi, gamma = transition(cylinder, self._period)
        self._phi = tuple(float(v) for v in phi.ravel())
        self._gamma = tuple(float(v) for v in gamma)
        self._l1, self._l2, self._l3 = (float(v) for v in placement_gains(phi, math.exp(-params.bandwidth_rad_s
                                                                                        * self._period)))
        self._structured = params.model == "coulomb"
        self._max_gap_s = GAP_PERIODS * self._period
        self.reset()

    def reset(self) -> None:
        self._x = self._v = 0.0
        self._r = 0.0                 # the random-walk part of d (all of d in the lumped model)
        self._coulomb = self.params.coulomb_n if self._structured else 0.0   # Fc^ (coulomb model)
        self._sign = 0.0              # the Coulomb sign in use
        # Fc^ is worth a jump at breakaway once the model's friction gave it (even Fc = 0 beside a
        # static level) or sliding taught it (1/adapt_rate of sliding); a model without friction
        # keeps d^ continuous across the first breakaway, as the lumped observer does.
        self._coulomb_known = self.params.static_n > 0.0 or self.params.coulomb_n > 0.0
        self._sliding_s = 0.0
        self._force = math.nan        # last measured pneumatic force (held over a missing frame)
        self._t: float | None = None
        self._t_measured = -math.inf
        self._rest_x, self._rest_t = math.nan, -math.inf   # where and since when the encoder is still

    @property
    def friction_n(self) -> float:
        return self._r + self._coulomb * self._sign

    @property
    def coulomb_n(self) -> float:
        return self._coulomb

    @property
    def coulomb_sign(self) -> float:
        """The sign the Coulomb part takes now: +-1 sliding, 0 stuck (or the lumped model)."""
        return self._sign

    def update(self, t: float, x1: float, x3: float, x4: float) -> tuple[float, float, float, float]:
        force = self._aa * x3 - self._ab * x4
        if force == force:
            self._force = force
        measured = x1 == x1
        # A gap, or a clock that went back (a caller that restarted its time without reset()):
        # restart, rather than correct without predicting and adapt with a negative dt.
        if self._t is None or t < self._t or (measured and t - self._t_measured > self._max_gap_s):
            return self._start(t, x1, measured)
        dt = t - self._t
        if dt > 0.0:
            self._predict(dt)
            self._t = t
        if measured:
            self._correct(x1, t, dt)
            self._t_measured = t
        return self._x, self._v, self.acceleration, self.friction_n

    @property
    def acceleration(self) -> float:
        force = self._force if self._force == self._force else 0.0
        return (force - self._cylinder.viscous_nspm * self._v - self.friction_n) * self._inv_m

    def _start(self, t: float, x1: float, measured: bool) -> tuple[float, float, float, float]:
        """First position (or the first after a gap): taken at rest, where the model's static friction
        holds as much of the pneumatic force as it can (none without friction in the model)."""
        if measured:
            self._x, self._v, self._t, self._t_measured = x1, 0.0, t, t
            self._sign = 0.0
            self._rest_x, self._rest_t = x1, t
            force = self._force if self._force == self._force else 0.0
            hold = self.params.static_n
            self._r = max(-hold, min(hold, force))
        return self._x, self._v, 0.0, self.friction_n

    def _predict(self, dt: float) -> None:
        force = self._force if self._force == self._force else 0.0
        d = self.friction_n
        if abs(dt - self._period) < 1e-3 * self._period:
            p, g = self._phi, self._gamma
        else:                                          # a late or skipped slot: the exact map for dt
            phi, gamma = transition(self._cylinder, dt)
            p, g = tuple(phi.ravel()), tuple(gamma)
        x, v = self._x, self._v
        self._x = x + p[1] * v + p[2] * d + g[0] * force
        self._v = p[4] * v + p[5] * d + g[1] * force

    def _correct(self, x1: float, t: float, dt: float) -> None:
        residual = x1 - self._x
        self._x += self._l1 * residual
        self._v += self._l2 * residual
        self._r += self._l3 * residual
        if self._structured:
            self._coulomb_mode(x1, t, dt)

    def _coulomb_mode(self, x1: float, t: float, dt: float) -> None:
        """d^ = r + Fc^ s with s = 0 stuck, +-1 sliding; the modes are judged on the encoder.

        Stuck (the encoder still by less than breakaway_motion_m for stuck_dwell_s): Fc^ s folds
        into r, d^ unchanged (r is whatever holds the piston). Breaking away (the encoder
        leaves the rest position by breakaway_motion_m): s = the direction moved and r = 0,
        d^ jumps to Fc^ s at once (the static part is gone) where a lumped observer takes
        tens of milliseconds. Sliding: a reversal of v^ beyond sliding_velocity_mps flips s
        (the Coulomb force flips), and r's mean drifts into Fc^ at adapt_rate_per_s.
        """
        p = self.params
        moved = x1 - self._rest_x
        if abs(moved) >= p.breakaway_motion_m:
            self._rest_x, self._rest_t = x1, t
            if self._sign == 0.0:
                self._sign = 1.0 if moved > 0.0 else -1.0
                if self._coulomb_known:
                    self._r = 0.0
                return
        elif self._sign != 0.0 and t - self._rest_t >= p.stuck_dwell_s:
            self._r += self._coulomb * self._sign
            self._sign = 0.0
            return
        if self._sign == 0.0:
            return
        v = self._v
        if abs(v) >= p.sliding_velocity_mps and (v > 0.0) != (self._sign > 0.0):
            self._sign = -self._sign
        self._sliding_s += dt
        if self._sliding_s * p.adapt_rate_per_s >= 1.0:
            self._coulomb_known = True
        moved_in = p.adapt_rate_per_s * dt * self._r * self._sign        # r's mean drifts into Fc^
        if self._coulomb + moved_in < 0.0:
            moved_in = -self._coulomb
        self._coulomb += moved_in
        self._r -= moved_in * self._sign
