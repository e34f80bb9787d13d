"""The plant physics: Eqs (1a)-(1d) of Wang, Kotta & Ke (2007) with friction, end stops,
valve dynamics and sensors. No I/O; the CAN node is built on top of this API."""

from plant_emulator.friction import FrictionParams
from plant_emulator.model import PlantParams, PlantState, derivatives, pack_params, paper_initial_state
from plant_emulator.plant import DEFAULT_SUBSTEP_S, Plant
from plant_emulator.sensors import SensorModel, SensorParams, SensorReadings
from plant_emulator.valve import ValveParams

__all__ = [
    "DEFAULT_SUBSTEP_S", "FrictionParams", "Plant", "PlantParams", "PlantState", "SensorModel",
    "SensorParams", "SensorReadings", "ValveParams", "derivatives", "pack_params", "paper_initial_state",
]
