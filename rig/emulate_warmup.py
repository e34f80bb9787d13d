"""The emulator's warm-up before its ready line: a short rehearsed session on a throwaway copy of the node.

What a cycle costs the first time it runs is paid here, not by the rig's first SYNCs: the paths the
node takes (NMT start, the rig's heartbeat, a SYNC answered on the spot and one prepared at the
setpoint, the enable that starts the model, the devices' heartbeats), the integrator on a moving
piston, the first allocations of each object a cycle makes (under the locked memory: the emulator
claims real time first, so those pages are faulted in here too). The copy has its own plant,
sensors (their own noise generator) and no faults, runs on a simulated clock into a port that sends
nothing: the real node's state and random sequences are untouched. Bounded: at most `syncs` SYNCs
and at most `budget_s` of wall time, whichever comes first (the ready line says which).
"""

from __future__ import annotations

import dataclasses
import math
import time

import can

from drivers.devices import ValveAmplifier
from drivers.health import BusHealth
from drivers.protocol import CanProtocol, NmtCommand, NmtState, next_sync_counter
from plant_emulator.faults import FaultParams
from plant_emulator.node import EmulatorNode, NodeParams
from plant_emulator.plant import Plant
from plant_emulator.sensors import SensorModel

REHEARSED_SYNCS = 200       # 0.2 s of model time: every cycle path many times, two rounds of the devices' heartbeats
BUDGET_S = 0.5              # wall time at most (about 0.05 s at steady state on this project's CI machine)
_SPOOL_FRACTION = 0.3       # of the valve's stroke, as a sine of 0.25 s: the piston moves both ways
_RIG_HEARTBEAT_EVERY = 100  # SYNCs


class _NowherePort:
    """The interface the node sends and receives through, with no bus behind it."""

    def __init__(self) -> None:
        self.health = BusHealth()

    def send(self, msg: can.Message) -> bool:
        return True

    def recv(self, timeout: float | None = 0.0) -> can.Message | None:
        return None


@dataclasses.dataclass(frozen=True)
class Rehearsal:
    seconds: float
    syncs_served: int
    travel_m: float          # how far the rehearsed piston moved: the integrator ran on moving states
    budget_s: float

    def describe(self) -> str:
        """For the ready line."""
        cut = " (cut short by the budget)" if self.seconds >= self.budget_s else ""
        return (f"warmed up in {self.seconds:.2f} s (at most {self.budget_s:g} s): "
                f"{self.syncs_served} SYNCs rehearsed{cut}")


def rehearse(params: NodeParams, plant: Plant, sensors: SensorModel, syncs: int = REHEARSED_SYNCS,
             budget_s: float = BUDGET_S) -> Rehearsal:
    """Run a session through a node built on these throwaway objects."""
    started = time.perf_counter()
    give_up = started + budget_s
    now = [0.0]
    params = dataclasses.replace(params, faults=FaultParams(), start_operational=False)
    node = EmulatorNode(params, plant, sensors, _NowherePort(), clock=lambda: now[0])   # type: ignore[arg-type]
    protocol = CanProtocol(params.node_ids)
    valves = [ValveAmplifier(protocol, None, index) for index in range(params.layout.valve_count)]
    max_spool_m = plant.params.cylinder.max_spool_m
    node.start(0.0)
    node.handle(protocol.message("NMT", int(NmtCommand.START), 0), 0.0)
    heartbeat = protocol.message("Heartbeat_RigMaster", int(NmtState.OPERATIONAL))
    counter = 0
    low = high = plant.state.x1
    for k in range(syncs):
        if time.perf_counter() >= give_up:
            break
        t = k * params.period_s
        now[0] = t
        if k % _RIG_HEARTBEAT_EVERY == 0:
            node.handle(heartbeat, t)
        counter = next_sync_counter(counter)
        node.handle(protocol.message("SYNC", counter), t)
        spool = _SPOOL_FRACTION * max_spool_m * math.sin(8 * math.pi * t)
        for valve in valves:
            node.handle(valve.setpoint_frame(spool, enable=True), t)
        node.service(t)
        low, high = min(low, plant.state.x1), max(high, plant.state.x1)
    return Rehearsal(time.perf_counter() - started, node.stats.syncs_served, high - low, budget_s)
