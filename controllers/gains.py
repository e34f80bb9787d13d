"""State-feedback gains K = (K1, K2, K3) for the linearised error dynamics e' = (A1 - B1 K) e.

A1 = [[0,1,0],[0,0,1],[0,0,-Kf/M]], B1 = [0,0,1] is a companion form, so the
closed-loop characteristic polynomial is s^3 + (Kf/M + K3) s^2 + K2 s + K1.
Matching it to prod(s - p_i) is exact for any pole set, repeated poles
included (scipy.signal.place_poles refuses a multiplicity above rank(B1) = 1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def validate_poles(poles: Sequence[complex | float]) -> tuple[complex, ...]:
    """Three poles with negative real parts, complex ones in conjugate pairs; else ValueError."""
    try:
        values = tuple(complex(p) for p in poles)
    except (TypeError, ValueError) as error:
        raise ValueError(f"poles must be numbers, got {poles!r}") from error
    if len(values) != 3:
        raise ValueError(f"need exactly 3 closed-loop poles for (A1, B1), got {len(values)}")
    for p in values:
        if not (math.isfinite(p.real) and math.isfinite(p.imag)):
            raise ValueError(f"pole {p} is not finite")
        if p.real >= 0.0:
            raise ValueError(f"pole {p} must have a negative real part for a stable tracking error")
    scale = max(abs(p) for p in values)
    unmatched = [p for p in values if abs(p.imag) > 1e-12 * scale]
    while unmatched:
        p = unmatched.pop()
        partner = min(unmatched, key=lambda c: abs(c - p.conjugate()), default=None)
        if partner is None or abs(partner - p.conjugate()) > 1e-9 * scale:
            raise ValueError(f"complex pole {p} needs its conjugate {p.conjugate()} in the set")
        unmatched.remove(partner)
    return values


def companion_matrices(viscous_per_mass: float) -> tuple[np.ndarray, np.ndarray]:
    """(A1, B1) of (13) for Kf/M = viscous_per_mass [1/s]."""
    a1 = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -viscous_per_mass]])
    b1 = np.array([[0.0], [0.0], [1.0]])
    return a1, b1


def gains_from_poles(poles: Sequence[complex | float], viscous_per_mass: float) -> tuple[float, float, float]:
    """K = (K1, K2, K3) placing the eigenvalues of A1 - B1 K at `poles` (rad/s)."""
    values = validate_poles(poles)
    coefficients = np.real_if_close(np.poly(np.array(values)), tol=1e6)
    c2, c1, c0 = (float(np.real(c)) for c in coefficients[1:])
    return (c0, c1, c2 - viscous_per_mass)
