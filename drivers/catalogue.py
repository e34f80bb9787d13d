"""The device catalogue: the rig's roles, the drivers each role may have, and per driver its class,
EDS file and emulator counterpart. The one place these are named.

Read by the config (`devices.<role>.driver`: which names a role takes, its default), rig.can_devices
(the class a role gets), drivers.eds (its EDS), rig.can_io, rig.bus_scan, rig.emulate and the
emulator's node (the roles; the counterpart, from plant_emulator.node_devices.COUNTERPARTS, keyed
by the `emulated_by` names below). A new driver is one class and one row of DRIVERS.

`dbc` is every role's other choice: the role's first driver (its class and frames, the DBC's)
without SDO bring-up. Classes are named "module:Class" and imported when a rig is built, so reading
the catalogue (the config does, for every command) loads neither python-can nor cantools.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal, get_args

Role = Literal["encoder", "pressures", "valve_a", "valve_b"]
ROLES: tuple[Role, ...] = get_args(Role)
VALVE_ROLES: tuple[Role, ...] = ("valve_a", "valve_b")
# The DBC message each role's device answers SYNC with (its TPDO; its SYNC divider)
TPDO_MESSAGES: dict[str, str] = {"encoder": "Encoder_Position", "pressures": "Pressures",
                                 "valve_a": "ValveA_Status", "valve_b": "ValveB_Status"}
DBC = "dbc"
HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Driver:
    """One row: a driver name as `devices.<role>.driver` says it, and what it brings."""

    name: str
    roles: tuple[Role, ...]        # which roles may have it
    # "module:Class", the rig's side: for the encoder a drivers.devices.PositionSensor made as
    # cls(protocol, resolution_m=, zero_offset_m=); the pressures a PressureSensor, cls(protocol);
    # a valve a Valve, cls(protocol, sink, valve_index)
    device: str
    eds: str                       # its EDS in drivers/ (object dictionary, PDO mapping; SDO bring-up reads it)
    emulated_by: str               # the emulator's counterpart (plant_emulator.node_devices.COUNTERPARTS)
    sdo: bool = True               # False: cyclic frames only, no SDO bring-up

    def device_class(self) -> Any:
        module, name = self.device.split(":")
        return getattr(importlib.import_module(module), name)

    @property
    def eds_path(self) -> Path:
        return HERE / self.eds


DRIVERS: tuple[Driver, ...] = (
    Driver("cia406", ("encoder",), "drivers.devices:Encoder", "encoder_cia406.eds", "encoder"),
    Driver("cia404", ("pressures",), "drivers.devices:PressureSensors", "pressures_cia404.eds", "pressure_transmitters"),
    Driver("cia408", VALVE_ROLES, "drivers.devices:ValveAmplifier", "valve_cia408.eds", "valve_amplifier"),
)


def drivers_of(role: str) -> tuple[str, ...]:
    """The driver names a role takes, its default first, `dbc` last."""
    return (*(row.name for row in DRIVERS if role in row.roles), DBC)


def default_driver(role: str) -> str:
    return drivers_of(role)[0]


def driver(role: str, name: str) -> Driver:
    """The row of a role's driver (`dbc`: the role's default without SDO); ValueError naming the choices."""
    if role not in ROLES:
        raise ValueError(f"{role} is not a device role (roles: {', '.join(ROLES)})")
    if name == DBC:
        return replace(driver(role, default_driver(role)), name=DBC, sdo=False)
    for row in DRIVERS:
        if row.name == name and role in row.roles:
            return row
    raise ValueError(f"{name} is not a driver for the {role} (use {' or '.join(drivers_of(role))})")


def roles_for(valve_count: int) -> tuple[Role, ...]:
    """The roles a rig has: the encoder, the pressures and one valve per valve of the layout."""
    return (*(role for role in ROLES if role not in VALVE_ROLES), *VALVE_ROLES[:valve_count])
