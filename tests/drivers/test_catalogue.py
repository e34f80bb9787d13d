"""drivers.catalogue: the roles and drivers named once; every row complete (class, EDS, emulator counterpart)."""

from __future__ import annotations

from dataclasses import fields

import pytest

from drivers import catalogue
from drivers.catalogue import DBC, DRIVERS, ROLES, TPDO_MESSAGES, VALVE_ROLES
from drivers.devices import PositionSensor, PressureSensor, Valve
from drivers.eds import device_type, load_od
from drivers.protocol import NodeIds
from plant_emulator.node_devices import COUNTERPARTS, EncoderDevice, PressureDevice, ValveDevice
from rig.config import Devices, Emulator, Nodes

PROTOCOL_OF_ROLE = {"encoder": PositionSensor, "pressures": PressureSensor, "valve_a": Valve, "valve_b": Valve}
COUNTERPART_OF_ROLE = {"encoder": EncoderDevice, "pressures": PressureDevice, "valve_a": ValveDevice,
                       "valve_b": ValveDevice}


@pytest.mark.parametrize("row", DRIVERS, ids=[row.name for row in DRIVERS])
def test_every_row_has_a_class_an_eds_and_an_emulator_counterpart(row: catalogue.Driver) -> None:
    cls = row.device_class()
    assert isinstance(cls, type)
    od = load_od(row.eds_path, 0x10)
    assert device_type(od) > 0
    assert row.emulated_by in COUNTERPARTS
    for role in row.roles:
        assert issubclass(COUNTERPARTS[row.emulated_by], COUNTERPART_OF_ROLE[role])
        assert all(hasattr(cls, name) for name in vars(PROTOCOL_OF_ROLE[role]) if not name.startswith("_"))


def test_every_role_has_a_default_driver_and_dbc_last() -> None:
    for role in ROLES:
        names = catalogue.drivers_of(role)
        assert names[0] == catalogue.default_driver(role) != DBC and names[-1] == DBC
        assert catalogue.driver(role, DBC).sdo is False
        assert catalogue.driver(role, DBC).device == catalogue.driver(role, names[0]).device
    assert set(TPDO_MESSAGES) == set(ROLES) and set(VALVE_ROLES) <= set(ROLES)


def test_a_driver_of_another_role_names_the_choices() -> None:
    with pytest.raises(ValueError, match=r"^cia408 is not a driver for the encoder \(use cia406 or dbc\)$"):
        catalogue.driver("encoder", "cia408")
    with pytest.raises(ValueError, match="is not a device role"):
        catalogue.driver("gripper", "dbc")


def test_the_roles_of_a_layout() -> None:
    assert catalogue.roles_for(1) == ("encoder", "pressures", "valve_a")
    assert catalogue.roles_for(2) == ROLES


def test_the_config_sections_of_the_roles_are_the_catalogues() -> None:
    """devices.*, can.nodes.* and emulator.absent take exactly the catalogue's roles (the rig's node besides)."""
    assert set(ROLES) <= set(Devices.model_fields)
    assert set(Nodes.model_fields) == {"rig", *ROLES} == {f.name for f in fields(NodeIds)}
    for role in ROLES:
        assert Devices.model_fields[role].default.driver == catalogue.default_driver(role)
    Emulator.model_validate({"absent": list(ROLES)})
    with pytest.raises(ValueError):
        Emulator.model_validate({"absent": ["gripper"]})
