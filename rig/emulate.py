"""`rig emulate CONFIG`: the plant emulator's CAN node as a process.

The config's true plant (plant.* with emulator.plant.* on top), sensors and
faults become plain parameter objects here; plant_emulator.node never sees
the config. One line when ready, one line of summary at the end; SIGINT,
SIGTERM and --duration end it with exit code 0.
"""

from __future__ import annotations

import signal
import sys
from types import FrameType
from typing import Any, TextIO

from controllers.types import ValveLayout
from drivers.bus import BusPort, accept_only, open_bus
from drivers.protocol import NodeIds, Protocol
from plant_emulator.faults import FaultParams
from plant_emulator.node import EmulatorNode, NodeParams
from plant_emulator.plant import Plant
from plant_emulator.sensors import SensorModel
from rig import build
from rig import config as cfg
from rig.config import ConfigError


def node_ids(nodes: cfg.Nodes) -> NodeIds:
    try:
        return NodeIds(rig=nodes.rig, encoder=nodes.encoder, pressures=nodes.pressures,
                       valve_a=nodes.valve_a, valve_b=nodes.valve_b)
    except ValueError as exc:
        raise ConfigError(f"can.nodes: {exc}") from None


def fault_params(faults: cfg.Faults) -> FaultParams:
    return FaultParams(**faults.model_dump())


def node_params(config: cfg.RigConfig) -> NodeParams:
    emulator = config.emulator
    return NodeParams(
        layout=ValveLayout(config.true_plant().valve.layout),
        node_ids=node_ids(config.can.nodes),
        period_s=config.loop.period_s,
        lockstep=config.loop.lockstep,
        heartbeat_period_s=config.can.heartbeat_period_s,
        rig_heartbeat_timeout_s=emulator.heartbeat_timeout_s,
        idle_step_s=emulator.idle_step_s,
        start_operational=emulator.start_operational,
        faults=fault_params(emulator.faults),
        eds={role: getattr(config.devices, role).eds for role in _ROLES if getattr(config.devices, role).eds},
        without_sdo=frozenset(role for role in _ROLES if getattr(config.devices, role).driver == "dbc"),
        absent=frozenset(emulator.absent),
        device_types=dict(emulator.device_types),
    )


_ROLES = ("encoder", "pressures", "valve_a", "valve_b")


def build_plant(config: cfg.RigConfig) -> Plant:
    true_plant = config.true_plant()
    return Plant(build.plant_params(true_plant), build.initial_state(true_plant), substep_s=config.emulator.substep_s)


def build_sensors(config: cfg.RigConfig) -> SensorModel:
    return SensorModel(build.sensor_params(config.emulator.sensors))


def build_node(config: cfg.RigConfig, port: BusPort) -> EmulatorNode:
    node = _node_or_config_error(node_params(config), config, port)
    accept_only(port.bus, node.listened_ids())   # foreign ids never reach the node (kernel filters on SocketCAN)
    return node


def open_port(config: cfg.RigConfig, params: NodeParams) -> BusPort:
    """The bus, dropping the devices' own frames (udp_multicast loops them back)."""
    own_ids = Protocol(params.node_ids).device_tx_ids(params.layout)
    return BusPort(open_bus(config.can.bus_kwargs()), own_ids=own_ids)


def emulate(config: cfg.RigConfig, duration_s: float | None = None, out: TextIO | None = None) -> int:
    """Run the emulator until SIGINT/SIGTERM or duration_s; 0 when it ended as asked."""
    out = out or sys.stdout
    if duration_s is not None and not duration_s > 0:
        raise ConfigError(f"--duration: must be > 0 s, got {duration_s:g}")
    params = node_params(config)
    build_plant(config).advance(config.loop.period_s, (0.0,) * params.layout.valve_count)  # compile before "ready"
    port = open_port(config, params)
    try:
        node = _node_or_config_error(params, config, port)
        accept_only(port.bus, node.listened_ids())
        stop = _StopOnSignals()
        with stop:
            node.start()
            print(_ready_line(config, params), file=out, flush=True)
            node.run(should_stop=stop.requested, duration_s=duration_s)
        print(f"emulator stopped ({stop.reason or 'duration'}): {node.summary()}", file=out, flush=True)
    finally:
        port.close()
    return 0


def _node_or_config_error(params: NodeParams, config: cfg.RigConfig, port: BusPort) -> EmulatorNode:
    try:
        return EmulatorNode(params, build_plant(config), build_sensors(config), port)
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


class _StopOnSignals:
    """SIGINT/SIGTERM set a flag the node's loop polls (it checks at least every idle step)."""

    def __init__(self) -> None:
        self.reason: str | None = None
        self._previous: dict[int, Any] = {}

    def requested(self) -> bool:
        return self.reason is not None

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        self.reason = signal.Signals(signum).name

    def __enter__(self) -> _StopOnSignals:
        for signum in (signal.SIGINT, signal.SIGTERM):
            self._previous[signum] = signal.signal(signum, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
