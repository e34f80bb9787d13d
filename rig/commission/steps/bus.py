"""bus: every expected device answers (NMT state, CANopen identity over SDO), as `rig bus scan` sees it."""

from __future__ import annotations

from rig.commission.session import CommissionError, Session
from rig.commission.steps.common import StepResult
from rig.commission.steps.settings import Settings


def step_bus(session: Session, settings: Settings) -> StepResult:
    result = StepResult("bus")
    config = session.config
    nodes = config.can.nodes
    roles = ["encoder", "pressures", "valve_a"] + (["valve_b"] if session.layout.valve_count > 1 else [])
    if session.sim:
        result.tables.append(("devices", ["role", "node", "state"],
                              [[r, f"{getattr(nodes, r):#04x}", "in-process model (--sim)"] for r in roles]))
        result.measurements = {"devices": {r: {"node": getattr(nodes, r), "state": "simulated"} for r in roles}}
        return result
    from rig import bus_scan  # canopen and the SDO client only when a bus is there

    session.say(f"bus: expecting {', '.join(f'{r} {getattr(nodes, r):#04x}' for r in roles)} on "
                f"{config.can.interface} {config.can.channel}")
    reports, others = bus_scan.scan(config)
    rows, devices = [], {}
    for r in reports:
        identity = r.identity
        ident = {k: getattr(identity, k) for k in ("device_type", "vendor_id", "product_code", "revision", "serial")
                 if identity is not None and getattr(identity, k, None) is not None}
        devices[r.role] = {"node": r.node_id, "driver": r.driver, "state": r.state or "silent", **ident}
        rows.append([r.role, f"{r.node_id:#04x}", r.driver, r.state or "-",
                     f"{ident['vendor_id']:#010x}/{ident['product_code']:#010x}" if "vendor_id" in ident else "-",
                     "ok" if r.problem is None else r.problem])
    result.tables.append(("bus scan", ["role", "node", "driver", "state", "vendor/product", "check"], rows))
    result.measurements = {"devices": devices, "unexpected_nodes": list(others)}
    problem = bus_scan.problems_line(reports)
    if problem:
        raise CommissionError(f"bus: {problem}")
    return result
