"""The calibration overlay (rig commission's output) as rig run / rig simulate load it, and the valve compensation."""

from __future__ import annotations

import math

import pytest

from controllers.types import Command, Reference, State, ValveLayout
from controllers.valve_compensation import ValveCompensation, ValveCompensationParams, compensate
from plant_emulator.faults import FaultParams
from plant_emulator.valve import flow_opening, spool_target
from rig import build
from rig.config import ConfigError, load_config


def test_overlay_merges_over_the_config_and_set_wins(tmp_path) -> None:
    overlay = tmp_path / "rig.calibration.yaml"
    overlay.write_text("plant:\n  mass_kg: 12.5\n  friction: {coulomb_n: 21.0}\ncalibration: {encoder_zero_counts: 345}\n"
                       "commissioning: {sensors: {encoder_noise_counts: 0.5}}\n")
    config = load_config(None, ["plant.friction.coulomb_n=30"], overlay)
    assert config.plant.mass_kg == 12.5
    assert config.plant.friction.coulomb_n == 30.0          # --set over the calibration
    assert config.plant.friction.viscous_nspm == 15.0       # untouched keys keep the config's value
    assert config.calibration.encoder_zero_counts == 345
    assert config.commissioning["sensors"]["encoder_noise_counts"] == 0.5


def test_a_bad_overlay_names_its_key(tmp_path) -> None:
    overlay = tmp_path / "bad.yaml"
    overlay.write_text("plant:\n  mass: 3\n")
    with pytest.raises(ConfigError, match="plant.mass: unknown key"):
        load_config(None, [], overlay)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(None, [], tmp_path / "missing.yaml")


@pytest.mark.parametrize("offset, band", [(6e-5, 3e-5), (-1.2e-4, 0.0), (0.0, 5e-5)])
def test_compensated_command_gives_the_opening_asked_for(offset: float, band: float) -> None:
    params = ValveCompensationParams(offset, band)
    for opening in (-4e-4, -3e-5, -5e-6, 5e-6, 2e-5, 6e-4):
        spool = spool_target(compensate(opening, params), offset, 1e-3)
        assert flow_opening(spool, band) == pytest.approx(opening, abs=1e-12)
    assert flow_opening(spool_target(compensate(0.0, params), offset, 1e-3), band) == 0.0


class _Law:
    layout = ValveLayout.FIVE_PORT

    def reset(self) -> None:
        pass

    def update(self, t: float, state: State, reference: Reference) -> Command:
        return Command((1e-4,), correction=1.5)


def test_wrapper_keeps_the_law_flags_and_build_wraps_only_when_known() -> None:
    wrapped = ValveCompensation(_Law(), ValveCompensationParams(2e-5, 1e-5))
    command = wrapped.update(0.0, State(0.0, 0.0, 3e5, 3e5), Reference(0.0, 0.0, 0.0, 0.0))
    assert command.spool_m[0] == pytest.approx(1e-4 - 2e-5 + 1e-5)
    assert command.correction == 1.5
    config = load_config(None, [])
    assert not isinstance(build.controller(config), ValveCompensation)
    config = load_config(None, ["plant.valve.null_offset_m=3e-5"])
    assert isinstance(build.controller(config), ValveCompensation)


def test_reversed_valve_fault_is_described() -> None:
    assert "reversed_valve" in FaultParams(reversed_valve=True).describe()
    assert FaultParams(reversed_valve=True).any
    assert not math.isnan(load_config(None, ["emulator.faults.reversed_valve=true"]).plant.mass_kg)
