"""Identification maths on recorded cycles: pure functions of numpy arrays (no I/O).

Everything is estimated from what the rig measures (encoder position, chamber
pressures, the commands it sent), never from the plant's parameters:

- noise: encoder and pressure standard deviations with the valve disabled;
- valve: the dead band's edges are where chamber A's pressure starts to change
  on a command staircase with the piston held against an end stop;
- breakaway: the net pressure force Aa pA - Ab pB at the last sample before the
  piston leaves its rest position (static friction);
- Coulomb and viscous: F = Fc sign(v) + Kf v fitted to the mean force of
  constant-velocity runs;
- mass: the measured force drives M x'' = F - Kf x' - Fc sign(x'), integrated over
  the step response and fitted to the measured position with scipy.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

# --------------------------------------------------------------------------- noise


@dataclass(frozen=True)
class Noise:
    encoder_std_counts: float
    encoder_span_counts: float
    pressure_std_pa: dict[str, float]
    pressure_mean_pa: dict[str, float]


def noise_levels(position_m: np.ndarray, pressures_pa: dict[str, np.ndarray], resolution_m: float,
                 spread: Callable[[np.ndarray], float] | None = None) -> Noise:
    """Standard deviations about a straight line (a slow drift is not noise); `spread` another estimator."""
    std = spread or _detrended_std
    counts = position_m / resolution_m
    return Noise(
        encoder_std_counts=std(counts),
        encoder_span_counts=float(np.nanmax(counts) - np.nanmin(counts)) if counts.size else math.nan,
        pressure_std_pa={name: std(p) for name, p in pressures_pa.items()},
        pressure_mean_pa={name: float(np.nanmean(p)) for name, p in pressures_pa.items()},
    )


def moving_noise_levels(position_m: np.ndarray, pressures_pa: dict[str, np.ndarray], resolution_m: float) -> Noise:
    """As `noise_levels`, for a piston that moves throughout (no still stretch to measure on).

    A free piston under a pressure imbalance accelerates: a curve, not a line, which a detrend
    would count as noise. At 1 kHz the motion is smooth from one sample to the next, so the
    second differences are the noise's alone: std(d2 y) = sqrt(6) std(y) for white noise.
    """
    return noise_levels(position_m, pressures_pa, resolution_m, spread=_second_difference_std)


def _second_difference_std(y: np.ndarray) -> float:
    y = y[np.isfinite(y)]
    if y.size < 4:
        return math.nan
    return float(np.std(np.diff(y, 2)) / math.sqrt(6.0))


def still_prefix(position_m: np.ndarray, tolerance_m: float) -> int:
    """How many leading samples stay within tolerance of the first ones (before a creep)."""
    ok = np.isfinite(position_m)
    if ok.sum() < 3:
        return 0
    start = float(np.median(position_m[ok][:10]))
    away = np.nonzero(ok & (np.abs(position_m - start) > tolerance_m))[0]
    return int(away[0]) if away.size else int(position_m.size)


def _detrended_std(y: np.ndarray) -> float:
    y = y[np.isfinite(y)]
    if y.size < 3:
        return math.nan
    t = np.arange(y.size, dtype=float)
    slope, intercept = np.polyfit(t, y, 1)
    std = float(np.std(y - (slope * t + intercept), ddof=2))
    return std if std > 1e-9 * max(1.0, float(np.max(np.abs(y)))) else 0.0   # a constant reads 0, not rounding noise


def rate_threshold(pressure_std_pa: float, samples: int, period_s: float, sigmas: float = 6.0) -> float:
    """The smallest pressure rate a least-squares slope over `samples` distinguishes from noise."""
    n = max(samples, 3)
    slope_std = pressure_std_pa * math.sqrt(12.0 / (n * (n * n - 1))) / period_s
    return max(sigmas * slope_std, 2.0e3)   # 2 kPa/s: well below any opening's flow, above drift


# --------------------------------------------------------------------------- valve


def band_edge(rates: list[tuple[float, float]], sign: float, threshold: float, back_levels: int = 6) -> float | None:
    """The command where chamber A's pressure rate leaves zero, on the side `sign`.

    rates: (command, rate) in staircase order (ascending for sign +1, descending for -1).
    Beyond the edge the rate grows linearly with the opening (sign (c - edge)): a hinge
    fitted by least squares to the quiet levels before the first active one and the active
    levels after it. A slow flow (an exhaust) crosses the threshold a few steps late, so the
    hinge may sit up to `back_levels` levels before the first active one.
    """
    active = [i for i, (_, r) in enumerate(rates) if r * sign > threshold]
    if not active:
        return None
    # The start of the last run of active levels (the staircase ends on it): an early blip,
    # or the drain of a chamber at the far end of the staircase, does not count.
    first = active[-1]
    while first - 1 in active:
        first -= 1
    used = rates[max(0, first - back_levels): first + 4]
    commands = np.array([c for c, _ in used])
    values = np.array([r for _, r in used]) * sign
    lo, hi = sorted((rates[max(0, first - back_levels)][0], rates[first][0]))
    best, best_error = 0.5 * (lo + hi), math.inf
    for edge in np.linspace(lo, hi, 201):
        opening = np.maximum(0.0, sign * (commands - edge))
        norm = float(opening @ opening)
        if norm <= 0.0:
            continue
        slope = float(opening @ values) / norm
        error = float(np.sum((values - slope * opening) ** 2))
        if slope > 0.0 and error < best_error:
            best, best_error = float(edge), error
    return best


def null_and_band(upper_edge: float, lower_edge: float) -> tuple[float, float]:
    """Null offset (spool minus command at rest) and dead band from the band's two edges."""
    centre = 0.5 * (upper_edge + lower_edge)
    return -centre, max(0.0, 0.5 * (upper_edge - lower_edge))


# --------------------------------------------------------------------------- breakaway


@dataclass(frozen=True)
class Breakaway:
    force_n: float
    position_m: float
    t_s: float
    index: int


def breakaway(t: np.ndarray, x: np.ndarray, force: np.ndarray, resolution_m: float,
              threshold_m: float) -> Breakaway | None:
    """The net force when the piston left its rest position (None if it never did).

    Motion is a departure of more than threshold_m from the rest position (the first
    samples); the breakaway instant is the last sample within one count of rest before it.
    """
    ok = np.isfinite(x) & np.isfinite(force)
    if ok.sum() < 10:
        return None
    t, x, force = t[ok], x[ok], force[ok]
    rest = float(np.median(x[: max(3, min(20, x.size // 10))]))
    moved = np.nonzero(np.abs(x - rest) > threshold_m)[0]
    if moved.size == 0:
        return None
    i = int(moved[0])
    while i > 0 and abs(x[i] - rest) > 0.75 * resolution_m:
        i -= 1
    window = force[max(0, i - 4): i + 1]
    return Breakaway(force_n=float(np.mean(window)), position_m=rest, t_s=float(t[i]), index=i)


# --------------------------------------------------------------------------- Coulomb, viscous


@dataclass(frozen=True)
class FrictionFit:
    coulomb_n: float
    viscous_nspm: float
    residual_rms_n: float
    points: list[tuple[float, float]]      # (mean velocity, mean of F - M a) per run, for the plot


def fit_coulomb_viscous(runs: list[Stretch], mass_kg: float) -> FrictionFit:
    """Least squares of mean(F - M a) = Fc sign(v) + Kf v over the constant-velocity runs.

    A "constant" velocity still swings with the pneumatic spring (the piston's mass on the
    air's stiffness, lightly damped): over a run the mean force is off by M times the mean
    acceleration, a few newtons, as much as the viscous term at low speed. Taking M a off
    (a from the rig's estimator, M from the step response) removes that.
    """
    if len(runs) < 3:
        raise ValueError("need at least three constant-velocity runs")
    # One point per run (its means): within a run the swing's F and v are not independent
    # enough to carry the viscous slope (the estimator's small lag biases it), between runs they are.
    points = [(float(np.mean(r.v)), float(np.mean(r.force - mass_kg * r.a))) for r in runs]
    v = np.array([p[0] for p in points])
    f = np.array([p[1] for p in points])
    design = np.column_stack([np.sign(v), v])
    (fc, kf), *_ = np.linalg.lstsq(design, f, rcond=None)
    residual = f - design @ np.array([fc, kf])
    return FrictionFit(float(fc), float(kf), float(np.sqrt(np.mean(residual**2))), points)


@dataclass(frozen=True)
class Stretch:
    """The samples of one constant-velocity run's steady part."""

    v: np.ndarray
    a: np.ndarray
    force: np.ndarray


def steady_stretch(v: np.ndarray, a: np.ndarray, force: np.ndarray, select: np.ndarray) -> Stretch | None:
    keep = select & np.isfinite(v) & np.isfinite(a) & np.isfinite(force)
    if keep.sum() < 20:
        return None
    return Stretch(v[keep], a[keep], force[keep])


# --------------------------------------------------------------------------- mass


@dataclass(frozen=True)
class MassFit:
    mass_kg: float
    residual_rms_m: float
    t_s: np.ndarray
    measured_m: np.ndarray
    model_m: np.ndarray


def simulate_response(t: np.ndarray, force: np.ndarray, mass_kg: float, coulomb_n: float, viscous_nspm: float,
                      x0: float, v0: float = 0.0) -> np.ndarray:
    """Position of a mass driven by the measured force against Coulomb and viscous friction.

    Semi-implicit Euler on the sample grid; a mass that slows to rest with the force below
    Coulomb friction stays at rest (it sticks), as the piston does.
    """
    x = np.empty_like(t)
    x[0], v = x0, v0
    for k in range(1, t.size):
        dt = t[k] - t[k - 1]
        f = force[k - 1]
        if v == 0.0 and abs(f) <= coulomb_n:
            accel = 0.0
        else:
            direction = math.copysign(1.0, v if v != 0.0 else f)
            accel = (f - viscous_nspm * v - coulomb_n * direction) / mass_kg
        v_new = v + accel * dt
        if v != 0.0 and v_new * v < 0.0:
            v_new = 0.0   # friction stops it; it does not push it backwards
        v = v_new
        x[k] = x[k - 1] + v * dt
    return x


def fit_mass(t: np.ndarray, x: np.ndarray, force: np.ndarray, coulomb_n: float, viscous_nspm: float,
             mass_guess_kg: float) -> MassFit:
    """The moving mass that makes the force-driven model follow the measured step response.

    The start velocity is fitted too: with little friction the piston does not come to rest
    on the air springs of its closed chambers, so the step starts from a moving piston (and
    the velocity estimate restarts with each motion, so it cannot say how fast).
    """
    ok = np.isfinite(t) & np.isfinite(x) & np.isfinite(force)
    t, x, force = t[ok], x[ok], force[ok]
    if t.size < 20:
        raise ValueError("step response too short to fit a mass")

    def from_rest(theta: np.ndarray) -> np.ndarray:
        return simulate_response(t, force, math.exp(theta[0]), coulomb_n, viscous_nspm, x[0]) - x

    def moving(theta: np.ndarray) -> np.ndarray:
        return simulate_response(t, force, math.exp(theta[0]), coulomb_n, viscous_nspm, x[0], theta[1]) - x

    guess = math.log(max(mass_guess_kg, 1e-3))
    rest = least_squares(from_rest, x0=[guess], bounds=([guess - 3.0], [guess + 3.0]), x_scale=[0.3])
    # From the at-rest fit on: the stick at v = 0 is a kink the joint fit should not have to start on.
    joint = least_squares(moving, x0=[rest.x[0], 1e-3], bounds=([guess - 3.0, -10.0], [guess + 3.0, 10.0]),
                          x_scale=[0.3, 0.1])
    theta = (rest.x[0], 0.0) if rest.cost <= joint.cost else (joint.x[0], joint.x[1])
    mass = math.exp(float(theta[0]))
    model = simulate_response(t, force, mass, coulomb_n, viscous_nspm, x[0], float(theta[1]))
    return MassFit(mass, float(np.sqrt(np.mean((model - x) ** 2))), t, x, model)
