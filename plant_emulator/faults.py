"""Fault injection for the emulator node: what goes wrong, and when.

No bus and no physics here: the node asks this object whether to drop a frame,
how long to hold it back, how much extra noise to add, and which timed faults
(stuck encoder, stuck valve, heartbeat silence) are due. Every random draw
comes from one seeded generator, so a faulty run repeats exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class FaultParams:
    """Faults to inject (times in seconds of model time, from the rig's arming on; None = never).

    drop_rate: probability that each sensor frame (encoder, pressures, valve status) is not sent.
    drop_after_s: the drops start then (0: from the first SYNC, before the rig arms).
    latency_s: every sensor frame leaves this long after its SYNC was handled.
    latency_after_s: the latency starts then (0: from the first SYNC).
    stuck_encoder_after_s: the encoder repeats its last count from then on.
    noisy_pressure_pa: extra Gaussian noise (std) on every pressure reading.
    stuck_valve_after_s: every valve spool freezes where it is.
    heartbeat_silence_after_s: the devices stop sending heartbeats (PDOs go on).
    reversed_valve: the valve is wired the other way round (A and B swapped): the
        spool moves opposite to every setpoint (a commissioning error to catch).
    """

    drop_rate: float = 0.0
    drop_after_s: float = 0.0
    latency_s: float = 0.0
    latency_after_s: float = 0.0
    stuck_encoder_after_s: float | None = None
    noisy_pressure_pa: float = 0.0
    stuck_valve_after_s: float | None = None
    heartbeat_silence_after_s: float | None = None
    reversed_valve: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        if not (0.0 <= self.drop_rate <= 1.0):
            raise ValueError(f"drop_rate must lie in [0, 1], got {self.drop_rate!r}")
        for name in ("latency_s", "noisy_pressure_pa", "drop_after_s", "latency_after_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        for name in ("stuck_encoder_after_s", "stuck_valve_after_s", "heartbeat_silence_after_s"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be None or a time >= 0 s, got {value!r}")

    @property
    def any(self) -> bool:
        return self != FaultParams(seed=self.seed)

    def describe(self) -> str:
        """The active faults as one short string ('none' when healthy)."""
        active = []
        for name, after in (("drop_rate", "drop_after_s"), ("latency_s", "latency_after_s"), ("noisy_pressure_pa", "")):
            if getattr(self, name):
                active.append(f"{name}={getattr(self, name):g}")
                if after and getattr(self, after):
                    active.append(f"{after}={getattr(self, after):g}")
        for name in ("stuck_encoder_after_s", "stuck_valve_after_s", "heartbeat_silence_after_s"):
            if getattr(self, name) is not None:
                active.append(f"{name}={getattr(self, name):g}")
        if self.reversed_valve:
            active.append("reversed_valve")
        return " ".join(active) or "none"


class FaultInjector:
    """Per-run fault state: seeded draws and one-shot timed faults."""

    def __init__(self, params: FaultParams) -> None:
        self.params = params
        self._rng = np.random.default_rng(params.seed)
        self.dropped = 0
        self.encoder_stuck = False
        self.valve_stuck = False
        self._pending = params.stuck_encoder_after_s is not None or params.stuck_valve_after_s is not None

    @property
    def timed_pending(self) -> bool:
        """Whether a stuck-encoder or stuck-valve fault is still to come (the node's cheap per-SYNC test)."""
        return self._pending

    def drop(self, elapsed_s: float) -> bool:
        """Whether to drop the next sensor frame (one draw per frame, only when a rate is set and due)."""
        rate = self.params.drop_rate
        if rate <= 0.0 or elapsed_s < self.params.drop_after_s:
            return False
        if rate >= 1.0 or self._rng.random() < rate:
            self.dropped += 1
            return True
        return False

    def latency_s(self, elapsed_s: float) -> float:
        """How long the next sensor frame is held back (0 before latency_after_s)."""
        return self.params.latency_s if elapsed_s >= self.params.latency_after_s else 0.0

    def extra_pressure_noise(self) -> tuple[float, float, float]:
        std = self.params.noisy_pressure_pa
        if std <= 0.0:
            return (0.0, 0.0, 0.0)
        a, b, s = self._rng.standard_normal(3) * std
        return (float(a), float(b), float(s))

    def encoder_sticks_now(self, elapsed_s: float) -> bool:
        """True once, when the stuck-encoder time is reached."""
        after = self.params.stuck_encoder_after_s
        if self.encoder_stuck or after is None or elapsed_s < after:
            return False
        self.encoder_stuck = True
        self._update_pending()
        return True

    def valve_sticks_now(self, elapsed_s: float) -> bool:
        """True once, when the stuck-valve time is reached."""
        after = self.params.stuck_valve_after_s
        if self.valve_stuck or after is None or elapsed_s < after:
            return False
        self.valve_stuck = True
        self._update_pending()
        return True

    def _update_pending(self) -> None:
        p = self.params
        self._pending = ((p.stuck_encoder_after_s is not None and not self.encoder_stuck)
                         or (p.stuck_valve_after_s is not None and not self.valve_stuck))

    def heartbeats_silent(self, elapsed_s: float) -> bool:
        after = self.params.heartbeat_silence_after_s
        return after is not None and elapsed_s >= after
