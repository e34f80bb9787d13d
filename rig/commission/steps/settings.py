"""Every number of the commissioning procedure (commissioning.settings.* in the config overrides any of them).

Grouped by the step that uses it; shared ones (moves, approaches) first. Fractions of
max_spool_m are spool openings; fractions of the stroke or of the soft range are distances.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rig.commission.session import CommissionError
from rig.config import RigConfig


@dataclass(frozen=True)
class Settings:
    # Moves and approaches (every step that moves the piston).
    approach_speed_mps: float = 0.08       # towards end stops (slow: the stop is met at this speed)
    approach_time_factor: float = 1.5      # an approach gets this times its travel at approach speed ...
    approach_time_extra_s: float = 2.0     # ... plus this, before it gives up
    move_speed_mps: float = 0.25           # positioning moves between tests, inside the soft limits
    move_braking_mps2: float = 0.3         # their braking before the target
    move_time_extra_s: float = 3.0         # a move gets its distance at its speed plus this
    move_kp: float = 0.1                    # moves: opening per velocity error, fraction of max_spool_m per m/s
    move_ki: float = 1.0                    # its integral, fraction of max_spool_m per (m/s) s
    move_opening_limit: float = 0.4         # fraction of max_spool_m
    stop_force: float = 0.4                 # an end stop holds against this fraction of Aa (supply - exhaust)
    settle_s: float = 0.3                   # valve at rest before a breakaway or step from rest
    diagnosis_min_samples: int = 10         # fewer finite samples: no verdict on which sign is wrong
    # sensors
    sensors_s: float = 0.5
    supply_tolerance: float = 0.15          # of (supply - exhaust): how far the supply may read off
    supply_present: float = 0.5             # below exhaust + this of (supply - exhaust): the supply is absent
    chamber_margin_pa: float = 0.3e5        # a chamber may read this far outside exhaust..supply
    encoder_steady_counts: float = 20.0     # span allowed with the valve disabled
    noise_min_samples: int = 20             # a still (or moving) stretch shorter than this: no noise from it
    # valve
    valve_range: float = 0.25               # null search over +- this fraction of max_spool_m
    valve_step: float = 0.005               # staircase step, fraction of max_spool_m
    valve_dwell_s: float = 0.04
    valve_settle_s: float = 0.005
    default_pressure_noise_pa: float = 500.0   # the rate threshold's noise when the sensors step has not run
    reversed_head_levels: int = 10          # a reversed valve fills A on the staircase's first levels ...
    reversed_tail_levels: int = 5           # ... or empties it on its last ones
    fill_opening: float = 0.05              # chamber A to mid pressure: this beyond the upper edge, fraction of max_spool_m
    fill_timeout_s: float = 2.0
    direction_opening: float = 0.03         # fraction of max_spool_m beyond the dead band
    direction_travel_m: float = 0.005
    direction_timeout_s: float = 3.0
    direction_min_travel: float = 0.5       # the check must move at least this of direction_travel_m
    # stroke
    stroke_tolerance: float = 0.02          # an end stop must appear within stroke_m (1 + this)
    stroke_min: float = 0.01                # less than this of stroke_m between the stops: the encoder is stuck
    stroke_update: float = 0.01             # the measured stroke replaces plant.stroke_m beyond this relative difference
    soft_limit_margin: float = 0.03         # of the usable stroke, at each end
    soft_limit_margin_min_m: float = 0.005
    # friction
    breakaway_positions: int = 3
    breakaway_span: float = 0.6             # the positions spread over this share of the soft range
    breakaway_opening: float = 0.03         # fraction of max_spool_m beyond the dead band
    breakaway_travel_m: float = 0.5e-3
    breakaway_timeout_s: float = 6.0
    breakaway_coast_s: float = 0.3
    motion_counts: float = 5.0              # moved: at least this many encoder counts ...
    motion_noise: float = 3.0               # ... and this many times the encoder noise ...
    motion_travel: float = 0.25             # ... and this share of breakaway_travel_m
    speeds_mps: tuple[float, ...] = (0.2, 0.45, 0.8)
    speed_run_span: float = 0.8             # constant-velocity runs over this share of the soft range
    speed_run_braking_mps2: float = 1.5     # their braking before the end (the constant part is what counts)
    steady_speed: float = 0.98              # the constant part: the reference above this share of the run's speed
    steady_skip: float = 0.4                # its first share left out (the transient)
    steady_min_samples: int = 20
    min_speed_runs: int = 3                 # constant-velocity stretches needed for the Coulomb/viscous fit
    step_start: float = 0.15                # the step response starts this share of the soft range above its low end
    step_opening: float = 0.12              # fraction of max_spool_m
    step_travel: float = 0.3                # fraction of the usable stroke
    step_timeout_s: float = 2.0
    step_coast_s: float = 0.5
    rest_speed_mps: float = 0.01            # the step response's window ends where the piston is back below this
    mass_fit_s: float = 0.3                 # the step response fitted from breakaway on (inertia dominates)
    mass_fit_min_samples: int = 20
    # tune
    poles: tuple[float, ...] = (10.0, 15.0, 20.0, 25.0, 30.0)
    compensations: tuple[Any, ...] = (False, "paper", "observer")   # controller.friction_compensation tried
    spool_headroom: float = 0.9             # a command beyond this of max_spool_m counts as saturated
    saturated_max: float = 0.02             # a candidate may be saturated at most this share of its running time
    bandwidth_per_pole: float = 8.0         # the estimator's bandwidth: this times the pole ...
    bandwidth_min_rad_s: float = 60.0       # ... at least this ...
    bandwidth_max_rate: float = 0.4         # ... at most this share of the loop rate (rad/s per Hz)
    verify_amplitude: float = 0.9           # the verification cosine spans this share of the soft range
    verify_period_s: float = 4.0            # the paper's: end to end in half a period
    verify_duration_s: float = 2.0

    @classmethod
    def from_config(cls, config: RigConfig) -> Settings:
        given = dict(config.commissioning.get("settings", {}) or {})
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(given) - known)
        if unknown:
            raise CommissionError(f"commissioning.settings.{unknown[0]}: unknown setting "
                                  f"(known: {', '.join(sorted(known))})")
        for name in ("speeds_mps", "poles", "compensations"):
            if name in given:
                given[name] = tuple(given[name])
        return cls(**given)

    def bandwidth_rad_s(self, pole: float, period_s: float) -> float:
        """The estimator's bandwidth for a pole: faster than the closed loop, well below the sampling rate."""
        return float(min(max(self.bandwidth_per_pole * pole, self.bandwidth_min_rad_s),
                         self.bandwidth_max_rate / period_s))
