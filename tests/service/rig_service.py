"""`rig emulate`, a bus monitor and `rig serve` inside one private network namespace (system tests, bench)."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from rig.netns import NetNs
from tests.service.server import ROOT, Service, start_service
from tests.system.rig_processes import UDP_CONFIG, start_emulator, stop


class BusMonitor:
    """tests/service/bus_monitor.py in the namespace: the wall-clock times of the valve's disable frames."""

    def __init__(self, ns: NetNs, config: Path) -> None:
        self.process = ns.popen([sys.executable, "-m", "tests.service.bus_monitor", str(config)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        self.safe: list[float] = []
        self.valve_safe: list[float] = []     # the valves' own word (EMCY 0x8130): the rig's heartbeat lost
        self.enabled: list[float] = []
        self._ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()
        if not self._ready.wait(30):
            raise RuntimeError("bus monitor did not start")

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            words = line.split()
            if words[:1] == ["ready"]:
                self._ready.set()
            elif words[:1] == ["SAFE"]:
                self.safe.append(float(words[1]))
            elif words[:1] == ["VALVE_SAFE"]:
                self.valve_safe.append(float(words[1]))
            elif words[:1] == ["ENABLED"]:
                self.enabled.append(float(words[1]))

    def safe_after(self, t: float, timeout_s: float = 10.0, valve_own: bool = False) -> float | None:
        """The first disable frame at or after wall time t (waiting up to timeout_s for it); valve_own: or
        a valve's EMCY saying it went safe itself (its heartbeat consumer), whichever came first."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            later = [s for s in self.safe + (self.valve_safe if valve_own else []) if s >= t]
            if later:
                return min(later)
            time.sleep(0.01)
        return None

    def wait_enabled_after(self, t: float, timeout_s: float = 60.0) -> float:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            later = [s for s in self.enabled if s >= t]
            if later:
                return later[0]
            time.sleep(0.02)
        raise TimeoutError("the valve was not enabled")


@contextmanager
def rig_service(ns: NetNs, tmp_path: Path, config: Path = UDP_CONFIG, args: tuple[str, ...] = ()
                ) -> Iterator[tuple[Service, BusMonitor]]:
    """The emulator, then the monitor, then `rig serve CONFIG` (health checks on: the real path)."""
    emulator = start_emulator(ns, config)
    monitor = BusMonitor(ns, config)
    service = None
    try:
        service = start_service(tmp_path / "data", config, args=args, popen=ns.popen, uds=tmp_path / "rig.sock")
        yield service, monitor
    finally:
        if service is not None and service.process.poll() is None:
            service.stop()
        stop(monitor.process)
        stop(emulator)


def wait_rig_state(service: Service, states: tuple[str, ...], timeout_s: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout_s
    with service.client("viewer") as client:
        while time.monotonic() < deadline:
            rig = client.get("/api/rig").json()
            if rig["state"] in states:
                return rig
            time.sleep(0.1)
    raise TimeoutError(f"the rig is {rig['state']} ({rig['health']['line']}), not {states}")
