"""Which driver each device gets: the config's `devices.<role>.driver`, looked up in drivers.catalogue.

The cyclic part of every driver is the DBC's (drivers.devices classes on the
generated codecs); a driver with SDO adds its EDS and the SDO settings that
bring-up writes and reads back. A new driver is one class and one catalogue row.
"""

from __future__ import annotations

from dataclasses import dataclass

from controllers.types import ValveLayout
from drivers import catalogue
from drivers.bringup import DeviceSpec, SdoSetting
from drivers.catalogue import ROLES, TPDO_MESSAGES, VALVE_ROLES
from drivers.devices import PositionSensor, PressureSensor, Valve
from drivers.eds import RPDO1_COMM, TPDO1_COMM, eds_path, load_od
from drivers.protocol import CanProtocol
from rig.config import ConfigError, RigConfig

RPDO_EVENT_DRIVEN = 255     # 0x1400:02: a setpoint is applied when it arrives


@dataclass(frozen=True)
class RigDevices:
    """What CanRig is given: the devices of the cycle and what bring-up must set on each."""

    encoder: PositionSensor
    pressures: PressureSensor
    valves: tuple[Valve, ...]
    specs: tuple[DeviceSpec, ...]
    notes: tuple[str, ...] = ()      # one warning line each (devices without SDO)
    without_counter: frozenset[str] = frozenset()   # roles whose TPDO carries no SYNC counter

    def by_role(self) -> dict[str, PositionSensor | PressureSensor | Valve]:
        return dict(zip(ROLES, (self.encoder, self.pressures, *self.valves), strict=False))

    @property
    def sdo_specs(self) -> tuple[DeviceSpec, ...]:
        return tuple(spec for spec in self.specs if spec.od is not None)


def device_roles(layout: ValveLayout) -> tuple[str, ...]:
    return catalogue.roles_for(layout.valve_count)


def driver_row(config: RigConfig, role: str) -> catalogue.Driver:
    """The catalogue's row of the driver the config gives a role (the config has checked the pair)."""
    return catalogue.driver(role, getattr(config.devices, role).driver)


def can_devices(config: RigConfig, protocol: CanProtocol) -> RigDevices:
    layout = ValveLayout(config.plant.valve.layout)
    roles = device_roles(layout)
    specs = tuple(device_spec(config, protocol, role) for role in roles)
    classes = {role: driver_row(config, role).device_class() for role in roles}
    resolution = protocol.encoder_resolution_m
    encoder: PositionSensor = classes["encoder"](
        protocol, resolution_m=resolution, zero_offset_m=config.calibration.encoder_zero_counts * resolution)
    pressures: PressureSensor = classes["pressures"](protocol)
    valves: tuple[Valve, ...] = tuple(classes[role](protocol, None, i)
                                      for i, role in enumerate(r for r in roles if r in VALVE_ROLES))
    without = [spec.label for spec in specs if spec.od is None]
    notes = (f"devices without SDO (driver dbc): {', '.join(without)}: their heartbeat times, RPDO deadline "
             f"and transmission types are neither set nor checked",) if without else ()
    without_counter = frozenset(role for role in roles if not getattr(config.devices, role).sync_counter)
    return RigDevices(encoder, pressures, valves, specs, notes, without_counter)


def device_spec(config: RigConfig, protocol: CanProtocol, role: str) -> DeviceSpec:
    device = getattr(config.devices, role)
    node_id = getattr(protocol.node_ids, role)
    if not driver_row(config, role).sdo:
        if not config.devices.allow_without_sdo:
            raise ConfigError(f"devices.{role}.driver: {device.driver} devices get no SDO bring-up; "
                              f"set devices.allow_without_sdo: true to run them anyway")
        return DeviceSpec(role, node_id, device.driver, None)
    try:
        od = load_od(eds_path(role, device.eds, device.driver), node_id)
    except ValueError as exc:
        raise ConfigError(f"devices.{role}.eds: {exc}") from None
    return DeviceSpec(role, node_id, device.driver, od, sdo_settings(config, protocol, role))


def sdo_settings(config: RigConfig, protocol: CanProtocol, role: str) -> tuple[SdoSetting, ...]:
    """What bring-up writes (and reads back) on one device."""
    settings = [
        SdoSetting(0x1017, 0, _ms(config.can.heartbeat_period_s, "can.heartbeat_period_s")),
        SdoSetting(TPDO1_COMM, 2, protocol.sync_divider(TPDO_MESSAGES[role]) or 1),
    ]
    if role in VALVE_ROLES:
        devices = config.devices
        deadline_s = rpdo_deadline_s(config)
        deadline_ms = _ms(deadline_s, "devices.rpdo_deadline_s")
        if deadline_s < 2 * config.loop.period_s:
            raise ConfigError(f"devices.rpdo_deadline_s: {deadline_s:g} s is under two loop periods "
                              f"({2 * config.loop.period_s:g} s): every late cycle would send the valve safe")
        consumer_ms = _ms(devices.consumer_heartbeat_s, "devices.consumer_heartbeat_s")
        if devices.consumer_heartbeat_s <= config.can.heartbeat_period_s:
            raise ConfigError(f"devices.consumer_heartbeat_s: {devices.consumer_heartbeat_s:g} s must exceed the "
                              f"rig's heartbeat period (can.heartbeat_period_s = {config.can.heartbeat_period_s:g} s)")
        settings += [
            SdoSetting(0x1016, 1, (protocol.node_ids.rig << 16) | consumer_ms),
            SdoSetting(RPDO1_COMM, 2, RPDO_EVENT_DRIVEN),
            SdoSetting(RPDO1_COMM, 5, deadline_ms),
        ]
    return tuple(settings)


def rpdo_deadline_s(config: RigConfig) -> float:
    """The valves' RPDO deadline: the config's, or as many loop periods as the rig's own staleness trip
    (safety.stale_cycles: 10 ms at 1 kHz by default), so a valve tolerates the loop's pauses as long
    as the loop tolerates the sensors'."""
    given = config.devices.rpdo_deadline_s
    return given if given is not None else config.safety.stale_cycles * config.loop.period_s


def _ms(seconds: float, key: str) -> int:
    ms = round(seconds * 1000)
    if not 1 <= ms <= 0xFFFF:
        raise ConfigError(f"{key}: {seconds:g} s is not 1..65535 ms, what the CANopen object holds")
    return ms
