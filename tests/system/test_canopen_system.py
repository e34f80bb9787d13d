"""canopen as an independent master, and `rig bus scan`, against `rig emulate` as separate processes
over udp_multicast in a private network namespace."""

from __future__ import annotations

import json
import sys

import pytest

from tests.plant_emulator.test_canopen_master import check_results
from tests.system.netns import UDP_CHANNEL, NetNs
from tests.system.rig_processes import ROOT, UDP_CONFIG, rig_argv, start_emulator, stop

pytestmark = [pytest.mark.slow, pytest.mark.system, pytest.mark.netns]


def test_canopen_master_against_the_emulator_process(netns: NetNs) -> None:
    emulator = start_emulator(netns, UDP_CONFIG)
    try:
        # a 100 ms deadline: two processes on a shared machine are held up for 1-25 ms now and then (and
        # longer under CI's load); what is checked is the valve's RPDO deadline behaviour, not the scheduler
        done = netns.run([sys.executable, "-m", "tests.plant_emulator.canopen_master", "udp_multicast", UDP_CHANNEL,
                          "100"], timeout=120, cwd=ROOT)
    finally:
        out, _ = stop(emulator)
    assert done.returncode == 0, done.stderr
    results = json.loads(done.stdout.strip().splitlines()[-1])
    check_results(results)
    assert "1 deadline trips" in out


def test_bus_scan_lists_the_emulated_nodes_and_names_a_missing_or_wrong_one(netns: NetNs) -> None:
    emulator = start_emulator(netns, UDP_CONFIG)
    try:
        ok = netns.run(rig_argv("bus", "scan", str(UDP_CONFIG)), timeout=60, cwd=ROOT)
        as_json = netns.run(rig_argv("bus", "scan", str(UDP_CONFIG), "--json"), timeout=60, cwd=ROOT)
    finally:
        stop(emulator)
    assert ok.returncode == 0, ok.stderr
    lines = ok.stdout.splitlines()
    for node, role, kind in (("0x10", "encoder", "0x00080196"), ("0x20", "pressures", "0x00010194"),
                             ("0x30", "valve_a", "0x00000198")):
        row = next(line for line in lines if line.startswith(node))
        assert role in row and kind in row and "0x48494c52" in row and row.endswith("ok")
    report = json.loads(as_json.stdout)
    assert report["ok"] and [n["identity"]["serial"] for n in report["nodes"]] == [0x10, 0x20, 0x30]

    emulator = start_emulator(netns, UDP_CONFIG, "--set", "emulator.absent=[pressures]",
                              "--set", "emulator.device_types={valve_a: 0x00000194}")
    try:
        bad = netns.run(rig_argv("bus", "scan", str(UDP_CONFIG)), timeout=60, cwd=ROOT)
    finally:
        stop(emulator)
    assert bad.returncode == 1
    message = bad.stderr.strip()
    assert "\n" not in message and message.startswith("rig bus scan: ")
    assert "pressures (node 0x20) did not answer" in message
    assert "valve_a (node 0x30): device type 0x00000194" in message
