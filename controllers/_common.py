"""Small float helpers shared by the laws (kept out of the public API)."""

from __future__ import annotations

from .types import CylinderParams, ValveLayout

SUPPLY_BRANCH = 1.0   # spool sign that connects a chamber to Ps
EXHAUST_BRANCH = -1.0  # spool sign that connects a chamber to Pe


def saturate(u: float, limit: float) -> float:
    """Clip u to +-limit; a NaN request gives 0 (closed valve), never a fully open one."""
    if u > limit:
        return limit
    if u < -limit:
        return -limit
    if u == u:
        return u
    return 0.0


def check_layout(cylinder: CylinderParams, expected: ValveLayout, law: str) -> None:
    """A law written for one valve layout refuses a cylinder wired for the other."""
    if cylinder.layout is not expected:
        raise ValueError(
            f"{law} needs a {expected.value} cylinder, but the cylinder layout is {cylinder.layout.value}"
        )


def check_gains(gains: tuple[float, ...]) -> tuple[float, float, float]:
    if len(gains) != 3:
        raise ValueError(f"gains must be (K1, K2, K3), got {gains!r}")
    return (float(gains[0]), float(gains[1]), float(gains[2]))

