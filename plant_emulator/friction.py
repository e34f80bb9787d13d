"""Friction: viscous (coefficient in CylinderParams.viscous_nspm), static and Coulomb.

Static/Coulomb follow the paper's K_{S-c} S(x2, x3, x4) with erratum 7: at
breakaway (x2 = 0, |Aa x3 - Ab x4| > Ks) the Coulomb force opposes the net
pressure force. The static and Coulomb magnitudes may depend on position:
a profile is a tuple of (x_m, force_n) points, interpolated linearly and held
constant beyond its ends; without a profile the scalar applies everywhere.

The breakaway threshold is max(Ks, Kc): a piston that broke away with a net
force below Kc would accelerate backwards, which no real seal does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import pairwise

Profile = tuple[tuple[float, float], ...]


def _check_profile(name: str, profile: Profile | None) -> None:
    if profile is None:
        return
    if len(profile) == 0:
        raise ValueError(f"FrictionParams.{name} needs at least one (x_m, force_n) point, or None")
    xs = []
    for point in profile:
        if len(point) != 2:
            raise ValueError(f"FrictionParams.{name} points must be (x_m, force_n) pairs, got {point!r}")
        x, force = float(point[0]), float(point[1])
        if not (math.isfinite(x) and math.isfinite(force)):
            raise ValueError(f"FrictionParams.{name} points must be finite, got {point!r}")
        if force < 0.0:
            raise ValueError(f"FrictionParams.{name} forces are magnitudes and must be >= 0, got {force}")
        xs.append(x)
    if any(b <= a for a, b in pairwise(xs)):
        raise ValueError(f"FrictionParams.{name} positions must be strictly increasing, got {xs}")


@dataclass(frozen=True, slots=True)
class FrictionParams:
    """Static (Ks) and Coulomb (Kc) friction magnitudes [N], optionally position-dependent.

    static_profile / coulomb_profile, when given, replace static_n / coulomb_n.
    """

    static_n: float = 0.0
    coulomb_n: float = 0.0
    static_profile: Profile | None = None
    coulomb_profile: Profile | None = None

    def __post_init__(self) -> None:
        for name in ("static_n", "coulomb_n"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"FrictionParams.{name} must be a finite force >= 0, got {value!r}")
        _check_profile("static_profile", self.static_profile)
        _check_profile("coulomb_profile", self.coulomb_profile)

    def static_points(self) -> Profile:
        return tuple(self.static_profile) if self.static_profile is not None else ((0.0, self.static_n),)

    def coulomb_points(self) -> Profile:
        return tuple(self.coulomb_profile) if self.coulomb_profile is not None else ((0.0, self.coulomb_n),)


def profile_value(x: float, packed, start: int, count: int) -> float:
    """Piecewise-linear profile stored as packed[start:start+count] positions, then forces."""
    forces = start + count
    if x <= packed[start]:
        return packed[forces]
    last = count - 1
    if x >= packed[start + last]:
        return packed[forces + last]
    i = 0
    while packed[start + i + 1] < x:
        i += 1
    x0 = packed[start + i]
    x1 = packed[start + i + 1]
    w = (x - x0) / (x1 - x0)
    return packed[forces + i] + w * (packed[forces + i + 1] - packed[forces + i])
