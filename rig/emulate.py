"""`rig emulate CONFIG`: the plant emulator's CAN node as a process.

The config's true plant (plant.* with emulator.plant.* on top), sensors and
faults become plain parameter objects here; plant_emulator.node never sees
the config. One line when ready, one line of summary at the end; SIGINT,
SIGTERM and --duration end it with exit code 0. "Ready" means at steady state: before the line, with
real time claimed, a short rehearsed session (rig.emulate_warmup, bounded; the line says how long it
took) has paid every first-call cost of a cycle, and its garbage is collected before the GC is frozen.
"""

from __future__ import annotations

import sys
from typing import TextIO

from controllers.types import ValveLayout
from drivers import catalogue
from drivers.bus import BusPort, accept_only, open_bus
from drivers.eds import eds_path
from drivers.protocol import CanProtocol
from plant_emulator.faults import FaultParams
from plant_emulator.node import EmulatorNode, NodeParams
from plant_emulator.plant import Plant
from plant_emulator.sensors import SensorModel
from rig import build
from rig import config as cfg
from rig.clock import release_realtime, settle_gc
from rig.config import ConfigError
from rig.emulate_warmup import rehearse
from rig.loop import StopRequest
from rig.process import claim_realtime, stop_on_signals, warm_up_plant


def fault_params(faults: cfg.Faults) -> FaultParams:
    return FaultParams(**faults.model_dump())


def node_params(config: cfg.RigConfig) -> NodeParams:
    """The emulator's node as the config describes it: each role impersonated by the counterpart of
    its configured driver (drivers.catalogue), with that driver's EDS."""
    emulator = config.emulator
    devices = {role: getattr(config.devices, role) for role in catalogue.ROLES}
    return NodeParams(
        layout=ValveLayout(config.true_plant().valve.layout),
        node_ids=build.node_ids(config.can.nodes),
        period_s=config.loop.period_s,
        lockstep=config.loop.lockstep,
        heartbeat_period_s=config.can.heartbeat_period_s,
        rig_heartbeat_timeout_s=emulator.heartbeat_timeout_s,
        idle_step_s=emulator.idle_step_s,
        start_operational=emulator.start_operational,
        faults=fault_params(emulator.faults),
        eds={role: str(eds_path(role, device.eds, device.driver)) for role, device in devices.items()},
        emulated_by={role: catalogue.driver(role, device.driver).emulated_by for role, device in devices.items()},
        without_sdo=frozenset(role for role, device in devices.items() if not catalogue.driver(role, device.driver).sdo),
        without_counter=frozenset(role for role, device in devices.items() if not device.sync_counter),
        absent=frozenset(emulator.absent),
        device_types={str(role): value for role, value in emulator.device_types.items()},
    )


def build_plant(config: cfg.RigConfig, warm_up: bool = False) -> Plant:
    """The true plant; warm_up first loads the compiled integrator (so it is loaded before "ready")."""
    true_plant = config.true_plant()
    params, initial = build.plant_params(true_plant), build.initial_state(true_plant)
    if warm_up:
        warm_up_plant(params, initial, config.emulator.substep_s, config.loop.period_s)
    return Plant(params, initial, substep_s=config.emulator.substep_s)


def build_sensors(config: cfg.RigConfig) -> SensorModel:
    return SensorModel(build.sensor_params(config.emulator.sensors))


def build_node(config: cfg.RigConfig, port: BusPort, plant: Plant | None = None,
               params: NodeParams | None = None) -> EmulatorNode:
    """The node the config describes (params: node_params(config), unless a caller changed some)."""
    node = _node_or_config_error(params or node_params(config), plant or build_plant(config), config, port)
    accept_only(port.bus, node.listened_ids())   # foreign ids never reach the node (kernel filters on SocketCAN)
    return node


def open_port(config: cfg.RigConfig, params: NodeParams) -> BusPort:
    """The bus, dropping the devices' own frames (udp_multicast loops them back)."""
    own_ids = CanProtocol(params.node_ids).device_tx_ids(params.layout)
    return BusPort(open_bus(config.can.bus_kwargs()), own_ids=own_ids)


def emulate(config: cfg.RigConfig, duration_s: float | None = None, out: TextIO | None = None) -> int:
    """Run the emulator until SIGINT/SIGTERM or duration_s; 0 when it ended as asked."""
    out = out or sys.stdout
    if duration_s is not None and not duration_s > 0:
        raise ConfigError(f"--duration: must be > 0 s, got {duration_s:g}")
    params = node_params(config)
    plant = build_plant(config, warm_up=True)   # before the port opens: no SYNC queues up meanwhile
    port = open_port(config, params)
    granted = None
    try:
        node = build_node(config, port, plant)
        # Real time by default: an emulator at normal priority answers after the rig's sensor wait.
        granted = claim_realtime(config.loop.realtime, "emulator", lockstep=config.loop.lockstep)
        for note in granted.notes:
            print(f"warning: {note}", file=sys.stderr, flush=True)
        warm_up = rehearse(params, build_plant(config), build_sensors(config))   # at the priority it serves at
        settle_gc(granted)
        stop = StopRequest()
        with stop_on_signals(stop.request):
            node.start()
            print(_ready_line(config, params) + f"; real time: {granted.granted()}; {warm_up.describe()}",
                  file=out, flush=True)
            node.run(should_stop=lambda: stop.reason is not None, duration_s=duration_s)
        print(f"emulator stopped ({stop.reason or 'duration'}): {node.summary()}", file=out, flush=True)
    finally:
        if granted is not None:
            release_realtime(granted)
        port.close()
    return 0


def _node_or_config_error(params: NodeParams, plant: Plant, config: cfg.RigConfig, port: BusPort) -> EmulatorNode:
    try:
        return EmulatorNode(params, plant, build_sensors(config), port)
    except ValueError as exc:
        if "EDS" in str(exc):
            raise ConfigError(f"devices: {exc}") from None
        raise


def _ready_line(config: cfg.RigConfig, params: NodeParams) -> str:
    bus = config.can.bus_kwargs()
    ids = params.node_ids
    nodes = " ".join(f"{role}={getattr(ids, role):#x}" for role in params.roles())
    if params.absent:
        nodes += f" (absent: {', '.join(sorted(params.absent))})"
    mode = f"lockstep {params.period_s * 1e3:g} ms per SYNC" if params.lockstep else "real time"
    boot = "operational" if params.start_operational else "pre-operational until NMT start"
    return (f"emulator ready on {bus.get('interface', 'default')} {bus.get('channel', '')}: "
            f"{params.layout.value}, {nodes}, {mode}, devices {boot}, faults: {params.faults.describe()}")

