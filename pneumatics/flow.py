"""The orifice flow law of (1c)-(1d), as plain float functions.

Both the controllers (which invert it) and the plant model (which integrates
it, after numba compiles these very functions) use this one definition, so the
model a controller knows and the emulated plant cannot drift apart.
"""

from __future__ import annotations

import math


def flow_ratio(pr: float, critical_ratio: float, subsonic_coefficient: float, k: float) -> float:
    """f~(pr) of the paper: 1 when choked (pr <= Cr), else Ck sqrt(pr^(2/k) - pr^((k+1)/k))."""
    if pr <= critical_ratio:
        return 1.0
    if pr >= 1.0:
        return 0.0
    return subsonic_coefficient * math.sqrt(pr ** (2.0 / k) - pr ** ((k + 1.0) / k))


def orifice_flux(
    p_from: float, p_to: float, sqrt_temperature: float,
    critical_ratio: float, subsonic_coefficient: float, k: float,
) -> float:
    """Signed Pu f~(Pd/Pu)/sqrt(T): positive when air flows from p_from to p_to (reverse flow negative)."""
    if p_from >= p_to:
        if p_from <= 0.0:
            return 0.0
        return p_from * flow_ratio(p_to / p_from, critical_ratio, subsonic_coefficient, k) / sqrt_temperature
    return -p_to * flow_ratio(p_from / p_to, critical_ratio, subsonic_coefficient, k) / sqrt_temperature


def chamber_flux(
    p_chamber: float, spool: float, supply_pa: float, exhaust_pa: float, sqrt_temperature: float,
    critical_ratio: float, subsonic_coefficient: float, k: float,
) -> float:
    """f^(x, Ps, Pe) for a chamber whose valve opening is `spool`.

    spool >= 0 connects the chamber to supply (flux from Ps into it), spool < 0
    to exhaust (flux from it to Pe); f^ * spool is then the inflow's sign.
    """
    if spool >= 0.0:
        return orifice_flux(supply_pa, p_chamber, sqrt_temperature, critical_ratio, subsonic_coefficient, k)
    return orifice_flux(p_chamber, exhaust_pa, sqrt_temperature, critical_ratio, subsonic_coefficient, k)
