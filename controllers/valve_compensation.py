"""Valve null offset and dead band compensation, as a wrapper around any law.

The laws compute the flow opening they want. A real valve opens
sign(s) (|s| - dead_band) for a spool s = command + null_offset (see
plant_emulator.valve), so the command that gives the opening u is

    command = u - null_offset + dead_band * clip(u / ramp, -1, 1)

The dead band is added in full once |u| exceeds `ramp`; below it the step is a
steep linear ramp, so a law asking for zero does not chatter between the band's
edges. The identified values come from `rig commission valve`.
"""

from __future__ import annotations

from dataclasses import dataclass

from .types import Command, Controller, Reference, State


@dataclass(frozen=True, slots=True)
class ValveCompensationParams:
    null_offset_m: float = 0.0
    dead_band_m: float = 0.0
    ramp_m: float = 2.0e-6      # opening over which the dead band step is blended in

    def __post_init__(self) -> None:
        if self.dead_band_m < 0.0:
            raise ValueError(f"dead_band_m must be >= 0, got {self.dead_band_m}")
        if self.ramp_m <= 0.0:
            raise ValueError(f"ramp_m must be > 0, got {self.ramp_m}")

    @property
    def active(self) -> bool:
        return self.null_offset_m != 0.0 or self.dead_band_m != 0.0


def compensate(opening_m: float, params: ValveCompensationParams) -> float:
    """The spool command that gives the flow opening opening_m on a valve with this null and band."""
    blend = max(-1.0, min(1.0, opening_m / params.ramp_m))
    return opening_m - params.null_offset_m + params.dead_band_m * blend


class ValveCompensation:
    """Wraps a law: its spool output is the opening wanted, the command sent is compensated."""

    def __init__(self, law: Controller, params: ValveCompensationParams) -> None:
        self.law = law
        self.layout = law.layout
        self.params = params

    def reset(self) -> None:
        self.law.reset()

    def update(self, t: float, state: State, reference: Reference) -> Command:
        command = self.law.update(t, state, reference)
        spool = tuple(compensate(u, self.params) for u in command.spool_m)
        requested = None
        if command.requested_m is not None:
            requested = tuple(compensate(u, self.params) for u in command.requested_m)
        return Command(spool, breakaway=command.breakaway, correction=command.correction, requested_m=requested)
