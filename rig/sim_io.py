"""The simulated rig: the plant model in-process, behind the same RigIO as the CAN devices.

The plant advances with the setpoint held between triggers (sample-and-hold at
the loop period), on whatever clock drives the loop. Sensors are either ideal
(the paper's full-state feedback, truth passed through) or the emulator's
sensor models (encoder quantisation, pressure offset and noise).
"""

from __future__ import annotations

import math

from plant_emulator.plant import Plant
from plant_emulator.sensors import SensorModel
from rig.rig_io import DeviceReport, Sample


class SimulatedRig:
    def __init__(
        self, plant: Plant, sensors: SensorModel | None = None,
        encoder_zero_counts: int = 0, encoder_resolution_m: float = 1e-6,
    ) -> None:
        self.plant = plant
        self.sensors = sensors
        self.valve_count = plant.params.valve_count
        self._zero = encoder_zero_counts
        self._resolution = encoder_resolution_m
        self._setpoint: tuple[float, ...] = (0.0,) * self.valve_count
        self._safe: tuple[float, ...] = self._setpoint
        self._last_trigger: float | None = None
        self._now = 0.0

    def configure(self, now_s: float) -> None:
        self._last_trigger = now_s

    def reset_faults(self) -> list[str]:
        return []        # the model's valve has no fault latch

    def arm(self, now_s: float) -> None:
        self._setpoint = self._safe

    def trigger(self, cycle: int, now_s: float) -> None:
        last = self._last_trigger if self._last_trigger is not None else now_s
        if now_s > last:
            self.plant.advance(now_s - last, self._setpoint)
        self._last_trigger = now_s
        self._now = now_s

    def collect(self, cycle: int, wait_until_s: float) -> Sample:
        plant = self.plant
        state = plant.state
        now = self._now
        if self.sensors is None:
            pa, pb, ps, x = state.x3, state.x4, plant.supply_pa, state.x1
        else:
            reading = self.sensors.sample(state, plant.supply_pa)
            x = (reading.encoder_counts - self._zero) * self._resolution
            pa, pb, ps = reading.pressure_a_pa, reading.pressure_b_pa, reading.pressure_supply_pa
        return Sample(
            position_m=x, pressure_a_pa=pa, pressure_b_pa=pb, pressure_supply_pa=ps,
            spool_actual_m=state.spool_m, position_time_s=now, pressure_time_s=now, valve_time_s=now,
            fresh_position=True, fresh_pressure=True, frames_received=2 + self.valve_count,
            true_position_m=state.x1, true_velocity_mps=state.x2,
            true_acceleration_mps2=plant.acceleration_mps2,
        )

    def send(self, spool_m: tuple[float, ...], now_s: float) -> None:
        self._setpoint = spool_m

    def fault(self, now_s: float) -> str | None:
        return None

    def make_safe(self) -> None:
        self._setpoint = self._safe

    def take_frames(self) -> tuple[()]:
        return ()   # no bus

    def close(self) -> DeviceReport:
        return DeviceReport(bus_load=math.nan)
