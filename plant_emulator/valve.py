"""Proportional valve: spool saturation, null offset, first-order lag, dead band.

Signal chain (per valve), documented once here and used by the integrator:

    commanded setpoint u_cmd [m]
      -> spool target   = clip(u_cmd + null_offset_m, +-CylinderParams.max_spool_m)
      -> spool position s follows the target with a first-order lag (time_constant_s;
         0 = ideal, s = target); a stuck spool stays where it is frozen
      -> flow opening   = sign(s) (|s| - dead_band_m) if |s| > dead_band_m else 0

The spool position s is what a real valve's position transducer reports; the
dead band models the overlap of the spool lands, so it is applied to the
opening that the orifice law sees, not to the reported position. The usable
opening is therefore max_spool_m - dead_band_m.

The functions below use only `math` so that numba can compile them unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class ValveParams:
    """Valve dynamics and imperfections; the stroke limit is CylinderParams.max_spool_m.

    time_constant_s: first-order spool lag (0 = ideal valve).
    null_offset_m: spool position minus command at rest (amplifier/spool null error).
    dead_band_m: spool overlap; |spool| below it gives no flow.
    stuck_at_m: None for a healthy valve, else the spool is frozen at this position
        (fault injection; Plant.set_valve_stuck changes it at run time).
    """

    time_constant_s: float = 0.0
    null_offset_m: float = 0.0
    dead_band_m: float = 0.0
    stuck_at_m: float | None = None

    def __post_init__(self) -> None:
        for name in ("time_constant_s", "null_offset_m", "dead_band_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"ValveParams.{name} must be finite, got {getattr(self, name)!r}")
        if self.time_constant_s < 0.0:
            raise ValueError(f"ValveParams.time_constant_s must be >= 0, got {self.time_constant_s}")
        if self.dead_band_m < 0.0:
            raise ValueError(f"ValveParams.dead_band_m must be >= 0, got {self.dead_band_m}")
        if self.stuck_at_m is not None and not math.isfinite(self.stuck_at_m):
            raise ValueError(f"ValveParams.stuck_at_m must be finite or None, got {self.stuck_at_m!r}")


def spool_target(command_m: float, null_offset_m: float, max_spool_m: float) -> float:
    """Where the spool goes for a command: command plus null offset, inside the stroke."""
    target = command_m + null_offset_m
    if target > max_spool_m:
        return max_spool_m
    if target < -max_spool_m:
        return -max_spool_m
    return target


def spool_after(spool_m: float, target_m: float, time_constant_s: float, elapsed_s: float) -> float:
    """Exact first-order lag over elapsed_s with a constant target (exact, so never stiff)."""
    if time_constant_s <= 0.0:
        return target_m
    return target_m + (spool_m - target_m) * math.exp(-elapsed_s / time_constant_s)


def flow_opening(spool_m: float, dead_band_m: float) -> float:
    """Signed opening the orifice sees: the spool travel beyond the overlap."""
    if spool_m > dead_band_m:
        return spool_m - dead_band_m
    if spool_m < -dead_band_m:
        return spool_m + dead_band_m
    return 0.0
