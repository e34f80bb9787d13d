"""`rig bus scan CONFIG`: which nodes answer, their NMT state, identity and device type, each against the config.

Listens for heartbeats (NMT state), reads 0x1000 and 0x1018 over SDO from every
CANopen device the config names, and asks every node id once (canopen's node
scanner) so that nodes the config does not know show up too. Exit 0 when every
expected node answers with the device type its EDS names; 1 with one line
otherwise.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from typing import TextIO

import canopen

from controllers.types import ValveLayout
from drivers.bringup import DeviceSpec, Identity, answers, read_identity, remote_node, sdo_network
from drivers.bus import open_bus
from drivers.protocol import CanProtocol, NmtState
from rig.build import master_listen_s, node_ids
from rig.can_devices import device_roles, device_spec, driver_row
from rig.can_io import refuse_another_master
from rig.config import RigConfig

STATE_NAMES = {int(s): s.name.lower().replace("_", "-") for s in NmtState}


@dataclass
class NodeReport:
    role: str
    node_id: int
    driver: str
    state: str | None                # NMT state of its heartbeat (None: no heartbeat heard)
    identity: Identity | None        # None: no SDO (dbc) or no answer
    expected_device_type: int | None
    problem: str | None = None

    @property
    def present(self) -> bool:
        return self.state is not None or self.identity is not None


def scan(config: RigConfig, listen_s: float | None = None) -> tuple[list[NodeReport], list[int]]:
    """Reports of the expected nodes, and the ids of other nodes that answered."""
    protocol = CanProtocol(node_ids(config.can.nodes))
    roles = device_roles(ValveLayout(config.plant.valve.layout))
    specs = [_spec_for_scan(config, protocol, role) for role in roles]
    listen = listen_s if listen_s is not None else max(0.3, 2.5 * config.can.heartbeat_period_s)
    bus = open_bus(config.can.bus_kwargs())
    try:
        _refuse_another_master(config, protocol, bus, [spec.node_id for spec in specs])
        with sdo_network(bus) as network:
            timeout = config.devices.sdo_timeout_s
            nodes = {spec.role: remote_node(network, spec, timeout) for spec in specs if spec.od is not None}
            states: dict[int, int] = {}
            for spec in specs:
                network.subscribe(0x700 + spec.node_id, lambda can_id, data, ts: states.__setitem__(can_id & 0x7F, data[0]) if data else None)
            network.scanner.search()
            time.sleep(listen)
            reports = [_report(spec, nodes.get(spec.role), states) for spec in specs]
            known = {spec.node_id for spec in specs} | {config.can.nodes.rig}
            others = sorted(set(network.scanner.nodes) - known)
    finally:
        bus.shutdown()
    return reports, others


def refuse_another_master_on_bus(config: RigConfig) -> None:
    """Open the configured bus, listen for another master (BusInUseError), close it: nothing is sent.
    `rig commission` does it before it claims real time (its motions' bring-ups listen again)."""
    protocol = CanProtocol(node_ids(config.can.nodes))
    nodes = [getattr(protocol.node_ids, role) for role in device_roles(ValveLayout(config.plant.valve.layout))]
    bus = open_bus(config.can.bus_kwargs())
    try:
        _refuse_another_master(config, protocol, bus, nodes)
    finally:
        bus.shutdown()


def _refuse_another_master(config: RigConfig, protocol: CanProtocol, bus, device_nodes: list[int]) -> None:
    """Before the scan's first request: a scan while a run goes on would disturb it."""
    refuse_another_master(bus, protocol, device_nodes, master_listen_s(config),
                          f"{config.can.interface} {config.can.channel}")
    bus.set_filters(None)   # the scan hears every node


def _spec_for_scan(config: RigConfig, protocol: CanProtocol, role: str) -> DeviceSpec:
    if not driver_row(config, role).sdo:   # listened to, not asked (allowed here without allow_without_sdo)
        return DeviceSpec(role, getattr(protocol.node_ids, role), getattr(config.devices, role).driver, None)
    return device_spec(config, protocol, role)


def _report(spec: DeviceSpec, node: canopen.RemoteNode | None, states: dict[int, int]) -> NodeReport:
    state = states.get(spec.node_id)
    report = NodeReport(spec.role, spec.node_id, spec.driver, STATE_NAMES.get(state, str(state)) if state is not None else None,
                        None, spec.expected_device_type)
    if node is not None and answers(node):
        try:
            report.identity = read_identity(node, spec)
        except RuntimeError as error:   # BringUpError: it answered 0x1000 but not the identity
            report.problem = str(error)
            return report
    if not report.present:
        report.problem = f"{spec.label} did not answer (no heartbeat{', no SDO' if spec.od is not None else ''})"
    elif spec.od is not None and report.identity is None:
        report.problem = f"{spec.label} sends heartbeats but gives no SDO answer"
    elif report.identity is not None and report.identity.device_type != spec.expected_device_type:
        report.problem = (f"{spec.label}: device type {report.identity.device_type:#010x}, its EDS ({spec.driver}) "
                          f"says {spec.expected_device_type:#010x}")
    return report


def print_scan(reports: list[NodeReport], others: list[int], as_json: bool, out: TextIO) -> None:
    if as_json:
        rows = [{**asdict(r), "identity": asdict(r.identity) if r.identity else None} for r in reports]
        print(json.dumps({"nodes": rows, "unexpected_nodes": others, "ok": all(r.problem is None for r in reports)}),
              file=out)
        return
    head = f"{'node':<6}{'role':<11}{'driver':<8}{'state':<17}{'device type':<13}{'vendor':<12}{'product':<12}" \
           f"{'revision':<12}{'serial':<12}check"
    print(head, file=out)
    for r in reports:
        i = r.identity
        ident = (f"{i.device_type:#010x}   {i.vendor_id:#010x}  {i.product_code:#010x}  {i.revision:#010x}  "
                 f"{i.serial:#010x}  ") if i else f"{'-':<13}{'-':<12}{'-':<12}{'-':<12}{'-':<12}"
        check = "ok" if r.problem is None else ("MISSING" if not r.present else "WRONG")
        print(f"{r.node_id:#04x}  {r.role:<11}{r.driver:<8}{r.state or '-':<17}{ident}{check}", file=out)
    if others:
        print("other nodes answering: " + ", ".join(f"{n:#04x}" for n in others), file=out)


def problems_line(reports: list[NodeReport]) -> str | None:
    problems = [r.problem for r in reports if r.problem]
    return "; ".join(problems) if problems else None
