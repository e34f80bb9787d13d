"""The composition root: one loop for every mode, the estimation each mode's devices allow."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig import build
from rig.clock import SimulatedClock
from rig.config import ConfigError, load_config
from rig.estimation import SensorEstimation, TruthEstimation
from rig.loop import RigLoop

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.mark.parametrize("sensors, expected", [("ideal", TruthEstimation), ("modelled", SensorEstimation)])
def test_a_simulation_estimates_from_the_truth_only_with_ideal_sensors(sensors: str, expected: type) -> None:
    config = load_config(CONFIGS / "paper.yaml", [f"simulate.sensors={sensors}"])
    loop = build.rig_loop(config, build.simulated_rig(config), SimulatedClock())
    assert isinstance(loop, RigLoop) and isinstance(loop.estimation, expected)


def test_the_rig_over_can_estimates_from_its_sensors_and_honours_duration() -> None:
    config = load_config(CONFIGS / "emulator-udp.yaml", ["can.interface=virtual", "can.channel=build-test"])
    loop = build.rig_loop(config, build.can_rig(config), SimulatedClock(), duration_s=0.5)
    assert isinstance(loop.estimation, SensorEstimation)
    assert loop.settings.duration_s == 0.5 and loop.settings.arm_fresh_cycles == config.loop.arm_fresh_cycles


def test_node_ids_that_collide_are_a_config_error() -> None:
    config = load_config(CONFIGS / "emulator-udp.yaml")
    nodes = config.can.nodes.model_copy(update={"pressures": config.can.nodes.encoder})
    with pytest.raises(ConfigError, match=r"^can\.nodes: "):
        build.node_ids(nodes)
