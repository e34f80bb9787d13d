"""Sensor models: a quantising position encoder and three pressure transmitters.

Encoder: counts = round(x1 / resolution) + zero offset (nearest count, so decoding
counts * resolution is unbiased within +-resolution/2). Pressure transmitters:
true absolute pressure + offset + Gaussian noise (std scaled by a fault multiplier),
drawn from a seeded numpy Generator so every run is reproducible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant_emulator.model import PlantState


@dataclass(frozen=True, slots=True)
class SensorParams:
    """Encoder and pressure transmitter characteristics (SI units, absolute pressures)."""

    encoder_resolution_m: float = 1.0e-6
    encoder_zero_counts: int = 0
    pressure_offset_a_pa: float = 0.0
    pressure_offset_b_pa: float = 0.0
    pressure_offset_supply_pa: float = 0.0
    pressure_noise_a_pa: float = 0.0
    pressure_noise_b_pa: float = 0.0
    pressure_noise_supply_pa: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.encoder_resolution_m) and self.encoder_resolution_m > 0.0):
            raise ValueError(f"encoder_resolution_m must be > 0, got {self.encoder_resolution_m!r}")
        for name in ("pressure_offset_a_pa", "pressure_offset_b_pa", "pressure_offset_supply_pa"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"SensorParams.{name} must be finite, got {getattr(self, name)!r}")
        for name in ("pressure_noise_a_pa", "pressure_noise_b_pa", "pressure_noise_supply_pa"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"SensorParams.{name} must be a standard deviation >= 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class SensorReadings:
    """What the sensors report for one sample."""

    encoder_counts: int
    pressure_a_pa: float
    pressure_b_pa: float
    pressure_supply_pa: float


class SensorModel:
    """Samples the plant state into sensor readings; fault hooks for the emulator."""

    def __init__(self, params: SensorParams) -> None:
        self.params = params
        self._rng = np.random.default_rng(params.seed)
        self._noise_std = np.array([params.pressure_noise_a_pa, params.pressure_noise_b_pa,
                                    params.pressure_noise_supply_pa])
        self._offsets = (params.pressure_offset_a_pa, params.pressure_offset_b_pa,
                         params.pressure_offset_supply_pa)
        self.noise_multiplier = 1.0
        self._encoder_frozen_at: int | None = None
        self._pressures_frozen_at: tuple[float, float, float] | None = None
        self._last: SensorReadings | None = None

    def encoder_counts(self, x1_m: float) -> int:
        return round(x1_m / self.params.encoder_resolution_m) + self.params.encoder_zero_counts

    def sample(self, state: PlantState, supply_pa: float) -> SensorReadings:
        """One reading of every sensor (frozen channels repeat their frozen value)."""
        if self._encoder_frozen_at is not None:
            counts = self._encoder_frozen_at
        else:
            counts = self.encoder_counts(state.x1)
        # Draw noise even for frozen channels so freezing one does not shift the others' sequence.
        noise = self._rng.standard_normal(3) * (self._noise_std * self.noise_multiplier)
        if self._pressures_frozen_at is not None:
            pa, pb, ps = self._pressures_frozen_at
        else:
            pa = state.x3 + self._offsets[0] + float(noise[0])
            pb = state.x4 + self._offsets[1] + float(noise[1])
            ps = supply_pa + self._offsets[2] + float(noise[2])
        self._last = SensorReadings(counts, pa, pb, ps)
        return self._last

    # --- fault hooks -------------------------------------------------------------------

    def freeze_encoder(self, counts: int | None = None) -> None:
        """The encoder keeps reporting `counts` (None: its last reading, or 0 before any)."""
        if counts is None:
            counts = self._last.encoder_counts if self._last is not None else self.params.encoder_zero_counts
        self._encoder_frozen_at = int(counts)

    def release_encoder(self) -> None:
        self._encoder_frozen_at = None

    def freeze_pressures(self) -> None:
        """All three transmitters keep reporting their last reading."""
        if self._last is None:
            raise ValueError("freeze_pressures needs one sample first")
        self._pressures_frozen_at = (self._last.pressure_a_pa, self._last.pressure_b_pa,
                                     self._last.pressure_supply_pa)

    def release_pressures(self) -> None:
        self._pressures_frozen_at = None

    def set_noise_multiplier(self, multiplier: float) -> None:
        """Scale every pressure noise std (extra-noise fault); 1 is nominal."""
        if not (math.isfinite(multiplier) and multiplier >= 0.0):
            raise ValueError(f"noise multiplier must be finite and >= 0, got {multiplier!r}")
        self.noise_multiplier = float(multiplier)
