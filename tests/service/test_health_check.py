"""What the health check makes of `rig bus scan` and `rig commission sensors` (their processes replaced by
recorded answers): offline, a fault, or healthy."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from rig.service import health

SCAN_OK = json.dumps({"nodes": [{"role": "encoder", "problem": None, "state": "operational", "identity": 1}]})
SCAN_MISSING = json.dumps({"nodes": [{"role": "valve_a", "problem": "no answer", "state": None, "identity": None}]})
SCAN_WRONG = json.dumps({"nodes": [{"role": "encoder", "problem": "product code 7, configured 8",
                                    "state": "operational", "identity": 7}]})


def answers(monkeypatch, scan: str, sensors: list[int]) -> list[list[str]]:
    calls: list[list[str]] = []
    sensor_codes = iter(sensors)

    def fake(args: list[str], timeout_s: float) -> subprocess.CompletedProcess:
        calls.append(args)
        if args[0] == "bus":
            return subprocess.CompletedProcess(args, 0, scan, "")
        code = next(sensor_codes)
        return subprocess.CompletedProcess(args, code, "", "" if code == 0 else "rig: pressure A reads 0.0 bar\n")

    monkeypatch.setattr(health, "_rig", fake)
    return calls


def test_a_missing_device_is_offline_not_a_fault(monkeypatch) -> None:
    answers(monkeypatch, SCAN_MISSING, [])
    assert health.check(Path("c.yaml")) == (False, "not answering: valve_a", False)


def test_a_wrong_identity_is_a_fault(monkeypatch) -> None:
    answers(monkeypatch, SCAN_WRONG, [])
    ok, line, fault = health.check(Path("c.yaml"))
    assert not ok and fault and "product code 7" in line


@pytest.mark.parametrize(("codes", "healthy"), [([0], True), ([1, 0], True), ([1, 1], False)])
def test_a_sensor_check_latches_a_fault_only_when_it_fails_twice(monkeypatch, codes, healthy) -> None:
    calls = answers(monkeypatch, SCAN_OK, codes)
    ok, line, fault = health.check(Path("c.yaml"))
    assert (ok, fault) == (healthy, not healthy)
    assert len([c for c in calls if c[0] == "commission"]) == len(codes)
    if not healthy:
        assert line == "rig: pressure A reads 0.0 bar"


def test_the_scan_alone_when_sensors_are_not_asked(monkeypatch) -> None:
    calls = answers(monkeypatch, SCAN_OK, [])
    assert health.check(Path("c.yaml"), sensors=False) == (True, "devices as configured", False)
    assert [c[0] for c in calls] == ["bus"]
