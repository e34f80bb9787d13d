"""canopen (the library) as an independent master against the emulator on python-can's virtual bus.

The same checks run across processes over udp_multicast in tests/system/test_canopen_system.py.
"""

from __future__ import annotations

import itertools
import threading
from pathlib import Path

import canopen
import pytest

from drivers.protocol import CanProtocol
from rig.build import node_ids
from rig.config import load_config
from rig.emulate import build_node, node_params, open_port
from tests.drivers.test_eds import SIGNAL_OBJECTS
from tests.plant_emulator.canopen_master import NODES, exercise, writes_for

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "emulator-udp.yaml"
_channels = itertools.count()
TPDO = {"encoder": "Encoder_Position", "pressures": "Pressures", "valve_a": "ValveA_Status"}


def dbc_map(message: str) -> list[list[int]]:
    codec = CanProtocol().codec(message)
    return [[*SIGNAL_OBJECTS[message][s.name], s.length] for s in sorted(codec.signals, key=lambda s: s.start_bit)]


def check_results(results: dict, served: int | None = None) -> None:
    """What every run of exercise() must show, in process or across processes."""
    protocol = CanProtocol(node_ids(load_config(CONFIG).can.nodes))
    for role, node_id in NODES.items():
        node = results["nodes"][role]
        read = node["read"]
        assert read["1000:00"] & 0xFFFF == {"encoder": 406, "pressures": 404, "valve_a": 408}[role]
        assert read["1018:00"] == 4 and read["1018:04"] == node_id      # serial number: the node id
        assert read["1001:00"] == 0 and read["1029:01"] == 0
        for key, write in node["write"].items():
            assert write["read"] == write["wrote"] and write["restored"], (role, key)
        assert len(node["write"]) == len(writes_for(role, node_id))
        assert node["abort_unknown_object"] == 0x06020000
        assert node["abort_unknown_subindex"] == 0x06090011
        assert node["abort_read_only"] == 0x06010002
        assert node["abort_too_long"] == 0x06070012 and node["abort_too_short"] == 0x06070013
        assert node["abort_value_range"] == 0x06090031       # value too high (0x1800:02 runs 1..240)
        assert "(emulated)" in node["segmented_upload"] and node["segmented_download"] == 300
        # canopen's RemoteNode built from our EDS reads back the PDO maps the DBC describes.
        assert node["tpdo_map"] == dbc_map(TPDO[role])
        assert node["tpdo_cob_id"] == protocol.frame_id[TPDO[role]]
        if role == "valve_a":
            assert node["rpdo_map"] == dbc_map("ValveA_Setpoint")
            assert node["rpdo_cob_id"] == protocol.frame_id["ValveA_Setpoint"]
    sync = results["sync"]
    # canopen's SYNC has no counter byte: answered all the same (the valve status on every 10th)
    if served is None:
        # across processes: most of the SYNCs sent are answered
        assert sync["tpdos_encoder"] >= 0.5 * sync["syncs_sent_about"]
        assert sync["tpdos_pressures"] >= 0.5 * sync["syncs_sent_about"]
    else:
        # in process the node shares one interpreter with the SYNC producer: after a pause it answers the
        # newest SYNC only (by design), so how many it served depends on the machine's load; each served
        # SYNC is one encoder and one pressures TPDO
        assert served > 0 and sync["tpdos_encoder"] == sync["tpdos_pressures"] == served
    assert 0 < sync["tpdos_valve_a"] < sync["tpdos_encoder"]
    deadline = results["deadline"]
    assert deadline["status_while_running"] & 0x01 and not deadline["status_while_running"] & 0x04
    assert deadline["status_after"] & 0x04 and deadline["status_after"] & 0x02   # safe position, fault
    assert 0x8250 in deadline["emcy_codes"] and 0x8130 not in deadline["emcy_codes"]   # heartbeat was alive
    assert deadline["setpoint_after"] == 0
    # Not before the deadline; the upper bound only guards against a hang (no wall-clock claim).
    assert results["deadline_ms"] / 1000 <= deadline["emcy_after_s"] < results["deadline_ms"] / 1000 + 10.0


@pytest.fixture
def virtual_channel():
    channel = f"canopen-master-{next(_channels)}"
    config = load_config(CONFIG, ["can.interface=virtual", f"can.channel={channel}"])
    node = build_node(config, open_port(config, node_params(config)))
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop.is_set,), daemon=True)
    thread.start()
    yield channel, node
    stop.set()
    thread.join(5)
    node.port.close()


def test_canopen_master_against_the_emulator_in_process(virtual_channel) -> None:
    channel, node = virtual_channel
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel)
    try:
        # Three threads share one interpreter on a shared machine: a 10 ms (or 100 ms) deadline would meet
        # their pauses, not the valve's. 2 s: the 200 setpoints keep the valve enabled unless a pause that long.
        results = exercise(network, deadline_ms=2000)
    finally:
        network.disconnect()
    check_results(results, served=node.stats.syncs_served)
    assert node.stats.deadline_trips == 1
