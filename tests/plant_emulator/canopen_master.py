"""`canopen` as an independent CANopen master against the emulator: what a new user would try.

exercise() runs every check and returns plain results (JSON-able), so the same checks run in
process (tests/plant_emulator/test_canopen_master.py, python-can's virtual bus) and across
processes (tests/system/test_canopen_system.py: `python -m tests.plant_emulator.canopen_master`
inside a network namespace over udp_multicast, printing the results as one JSON line).
Only canopen, python-can and our EDS files are used here: no code of the rig.
"""

from __future__ import annotations

import json
import sys
import threading
import time

import can
import canopen
from canopen.objectdictionary import ODArray, ODRecord
from canopen.sdo import SdoAbortedError

from drivers.eds import eds_path

NODES = {"encoder": 0x10, "pressures": 0x20, "valve_a": 0x30}
RIG_NODE = 0x01
MANDATORY = (0x1000, 0x1001, 0x1017, 0x1018, 0x1029, 0x1800, 0x1A00)
VALVE_MANDATORY = (0x1016, 0x1400, 0x1600)
EMCY_RPDO_TIMEOUT = 0x8250


def writes_for(role: str, node_id: int) -> list[tuple[int, int, int]]:
    """A new valid value for every writable mandatory object (written, read back, then restored)."""
    writes = [(0x1017, 0, 250), (0x1029, 1, 1), (0x1800, 2, 5), (0x1800, 3, 10), (0x1800, 5, 20)]
    if role.startswith("valve"):
        writes += [(0x1016, 1, (RIG_NODE << 16) | 500), (0x1400, 2, 254), (0x1400, 5, 25)]
    return writes


def _subindices(od, index: int) -> list[int]:
    entry = od[index]
    return list(entry.subindices) if isinstance(entry, (ODRecord, ODArray)) else [0]


def _abort(call) -> int | None:
    try:
        call()
    except SdoAbortedError as error:
        return error.code
    return None


def check_node(network: canopen.Network, role: str, node_id: int) -> dict:
    node = canopen.RemoteNode(node_id, str(eds_path(role)))
    network.add_node(node)
    od = node.object_dictionary
    out: dict = {"read": {}, "write": {}}
    indices = MANDATORY + (VALVE_MANDATORY if role.startswith("valve") else ())
    for index in indices:
        for sub in _subindices(od, index):
            var = od[index] if sub == 0 and not isinstance(od[index], (ODRecord, ODArray)) else od[index][sub]
            out["read"][f"{index:04x}:{sub:02x}"] = var.decode_raw(node.sdo.upload(index, sub))
    for index, sub, value in writes_for(role, node_id):
        var = od[index][sub] if isinstance(od[index], (ODRecord, ODArray)) else od[index]
        before = node.sdo.upload(index, sub)
        node.sdo.download(index, sub, var.encode_raw(value))
        back = var.decode_raw(node.sdo.upload(index, sub))
        node.sdo.download(index, sub, before)
        out["write"][f"{index:04x}:{sub:02x}"] = {"wrote": value, "read": back,
                                                   "restored": node.sdo.upload(index, sub) == before}
    out["abort_unknown_object"] = _abort(lambda: node.sdo.upload(0x5555, 0))
    out["abort_unknown_subindex"] = _abort(lambda: node.sdo.upload(0x1018, 9))
    out["abort_read_only"] = _abort(lambda: node.sdo.download(0x1000, 0, b"\x00\x00\x00\x00"))
    out["abort_too_long"] = _abort(lambda: node.sdo.download(0x1017, 0, b"\x01\x02\x03\x04"))
    out["abort_too_short"] = _abort(lambda: node.sdo.download(0x1800, 3, b"\x01"))
    out["abort_value_range"] = _abort(lambda: node.sdo.download(0x1800, 2, b"\xfe"))   # 254: not synchronous
    out["segmented_upload"] = node.sdo.upload(0x1008, 0).decode()                     # > 4 bytes
    node.sdo.download(0x1017, 0, (300).to_bytes(2, "little"), force_segment=True)
    out["segmented_download"] = int.from_bytes(node.sdo.upload(0x1017, 0), "little")
    node.sdo.download(0x1017, 0, (100).to_bytes(2, "little"))
    node.tpdo.read()
    out["tpdo_map"] = [[v.index, v.subindex, v.length] for v in node.tpdo[1].map]
    out["tpdo_cob_id"] = node.tpdo[1].cob_id
    if role.startswith("valve"):
        node.rpdo.read()
        out["rpdo_map"] = [[v.index, v.subindex, v.length] for v in node.rpdo[1].map]
        out["rpdo_cob_id"] = node.rpdo[1].cob_id
    return out


def sync_answers(network: canopen.Network, seconds: float = 0.5) -> dict:
    """NMT start, then canopen's own SYNC producer (no counter byte) at 1 kHz: TPDOs per node."""
    counts = dict.fromkeys(NODES, 0)
    lock = threading.Lock()

    def counter(role: str):
        def on_frame(can_id: int, data: bytearray, timestamp: float) -> None:
            with lock:
                counts[role] += 1
        return on_frame

    for role, node_id in NODES.items():
        network.subscribe(0x180 + node_id, counter(role))
    network.nmt.send_command(0x01)          # start all
    time.sleep(0.1)
    network.sync.start(0.001)
    started = time.perf_counter()
    time.sleep(seconds)
    network.sync.stop()
    elapsed = time.perf_counter() - started
    _until_quiet(counts, lock)
    return {"syncs_sent_about": round(elapsed / 0.001), **{f"tpdos_{r}": n for r, n in counts.items()}}


def _until_quiet(counts: dict[str, int], lock: threading.Lock, timeout_s: float = 5.0) -> None:
    """Until the last answers are in: no new TPDO for 0.1 s (a loaded machine delivers them late)."""
    deadline = time.perf_counter() + timeout_s
    last = None
    while time.perf_counter() < deadline:
        with lock:
            now = dict(counts)
        if now == last:
            return
        last = now
        time.sleep(0.1)


def deadline(network: canopen.Network, deadline_ms: int = 10) -> dict:
    """Setpoints stopped while the master's heartbeat goes on: the valve goes safe with EMCY 0x8250."""
    valve = network[NODES["valve_a"]]
    valve.sdo.download(0x1400, 5, deadline_ms.to_bytes(2, "little"))
    emcys: list[tuple[int, float]] = []
    network.subscribe(0x80 + NODES["valve_a"],
                      lambda can_id, data, ts: emcys.append((int.from_bytes(data[:2], "little"), time.perf_counter())))
    beat = network.send_periodic(0x700 + RIG_NODE, b"\x05", 0.05)     # the master's heartbeat, operational
    try:
        setpoint = (0x0001).to_bytes(2, "little") + (2000).to_bytes(2, "little", signed=True)  # enable, 0.2 mm
        last = time.perf_counter()
        for _ in range(200):
            network.send_message(0x200 + NODES["valve_a"], setpoint)
            last = time.perf_counter()
            time.sleep(0.001)
        # the status is read while setpoints keep coming: an SDO round trip longer than the deadline (a
        # loaded machine) must not be what trips the valve
        status: list[int] = []
        reader = threading.Thread(target=lambda: status.append(int.from_bytes(valve.sdo.upload(0x6041, 0), "little")))
        reader.start()
        while reader.is_alive():
            network.send_message(0x200 + NODES["valve_a"], setpoint)
            time.sleep(0.001)
        status_while_running = status[0]
        network.send_message(0x200 + NODES["valve_a"], setpoint)
        last = time.perf_counter()
        # Past the deadline the valve goes safe: wait for its EMCY (a hang guard, not a wall-clock claim).
        until = last + deadline_ms / 1000 + 10.0
        time.sleep(deadline_ms / 1000)
        while not any(code == EMCY_RPDO_TIMEOUT for code, _ in emcys) and time.perf_counter() < until:
            time.sleep(0.01)
        status_after = int.from_bytes(valve.sdo.upload(0x6041, 0), "little")
        setpoint_after = int.from_bytes(valve.sdo.upload(0x6300, 1), "little", signed=True)
    finally:
        beat.stop()
    timeout = [t - last for code, t in emcys if code == EMCY_RPDO_TIMEOUT]
    return {"status_while_running": status_while_running, "status_after": status_after,
            "setpoint_after": setpoint_after, "emcy_codes": [code for code, _ in emcys],
            "emcy_after_s": timeout[0] if timeout else None}


def exercise(network: canopen.Network, deadline_ms: int = 10) -> dict:
    results = {"nodes": {role: check_node(network, role, node_id) for role, node_id in NODES.items()}}
    results["sync"] = sync_answers(network)
    results["deadline"] = deadline(network, deadline_ms)
    results["deadline_ms"] = deadline_ms
    return results


def main() -> None:
    """python -m tests.plant_emulator.canopen_master INTERFACE CHANNEL [DEADLINE_MS]: one JSON line of results."""
    network = canopen.Network()
    network.connect(interface=sys.argv[1], channel=sys.argv[2])
    try:
        print(json.dumps(exercise(network, int(sys.argv[3]) if len(sys.argv) > 3 else 10)), flush=True)
    finally:
        network.disconnect()


if __name__ == "__main__":
    can.util.set_logging_level("error")
    main()
