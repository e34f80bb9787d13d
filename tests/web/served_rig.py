"""A real `rig serve` beside a real `rig emulate`, both inside a private network namespace, the
service's port reachable from the default namespace at 127.0.0.1 (rig.netns.PortForward).

Why this way round: the CAN traffic (udp_multicast) must stay inside the namespace, and so must
everything that opens the bus: the service's health checks and its job children. Running the whole
service inside keeps it exactly as `rig serve` runs (no test hooks in it); only its HTTP port is
relayed out, so the browser (and Playwright's driver) stay in the default namespace as a user's would,
talking to 127.0.0.1. A netns has its own loopback, so without the relay the browser would have to
run inside the namespace too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.netns import NetNs, PortForward
from tests.system.rig_processes import ROOT, UDP_CONFIG, start_emulator

SERVICE_PORT = 8750
ROLES = {"olga": "operator", "victor": "viewer", "sue": "submitter"}


def rig_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "rig.cli", *args]


def add_token(data: Path, name: str, role: str) -> str:
    done = subprocess.run(rig_command("serve", "token", "add", name, "--role", role, "--data", str(data)),
                          capture_output=True, text=True, timeout=120, cwd=ROOT, env=_env())
    if done.returncode != 0:
        raise RuntimeError(f"rig serve token add {name}: {done.stderr.strip()}")
    return done.stdout.strip().split()[-1]


def _env() -> dict[str, str]:
    return dict(os.environ)


@dataclass
class ServedRig:
    ns: NetNs
    data: Path
    tokens: dict[str, str]
    forward: PortForward
    processes: list[subprocess.Popen] = field(default_factory=list)

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.forward.port}"

    def api(self, path: str, token: str | None = None, method: str = "GET", body: Any = None,
            timeout: float = 30.0) -> tuple[int, Any]:
        """One request as any client would send it; (status, parsed JSON or raw bytes)."""
        headers = {"Accept": "application/json"}
        if token:
            headers["Authorization"] = f"Bearer {token}"
        data = None
        if body is not None:
            data = json.dumps(body).encode()
            headers["Content-Type"] = "application/json"
        request = urllib.request.Request(self.base + path, data=data, headers=headers, method=method)
        try:
            with urllib.request.urlopen(request, timeout=timeout) as answer:
                status, raw, kind = answer.status, answer.read(), answer.headers.get("content-type", "")
        except urllib.error.HTTPError as error:
            status, raw, kind = error.code, error.read(), error.headers.get("content-type", "")
        return status, json.loads(raw) if "json" in kind and raw else raw

    def get(self, path: str, role: str = "operator") -> Any:
        status, body = self.api(path, self.token(role))
        assert status == 200, (path, status, body)
        return body

    def token(self, role: str) -> str:
        return next(self.tokens[name] for name, r in ROLES.items() if r == role)

    def wait_for(self, what: str, check, timeout_s: float = 120.0, every_s: float = 0.2) -> Any:
        deadline = time.monotonic() + timeout_s
        last = None
        while time.monotonic() < deadline:
            last = check()
            if last:
                return last
            time.sleep(every_s)
        raise TimeoutError(f"{what} within {timeout_s:.0f} s (last: {last!r})")

    def wait_for_job_end(self, job_id: int, timeout_s: float = 180.0) -> dict:
        from rig.service.scheduler import FINAL

        return self.wait_for(f"job {job_id} to end", lambda: (j := self.get(f"/api/jobs/{job_id}"))["state"] in FINAL
                             and j, timeout_s)

    def wait_idle(self, timeout_s: float = 120.0) -> dict:
        return self.wait_for("the rig idle", lambda: (r := self.get("/api/rig"))["state"] == "idle" and r, timeout_s)


def start_served_rig(ns: NetNs, data: Path, config: Path = UDP_CONFIG) -> ServedRig:
    tokens = {name: add_token(data, name, role) for name, role in ROLES.items()}
    emulator = start_emulator(ns, config, ready_timeout_s=180.0)
    log = open(data / "serve.log", "w")  # noqa: SIM115 - closed with the process by the caller's teardown
    service = ns.popen(rig_command("serve", str(config), "--data", str(data), "--port", str(SERVICE_PORT),
                                   "--health-every", "3600"),
                       stdout=log, stderr=subprocess.STDOUT, cwd=ROOT, env=_env())
    forward = PortForward(ns, SERVICE_PORT)
    served = ServedRig(ns, data, tokens, forward, [emulator, service])

    def healthy() -> bool:
        if service.poll() is not None:
            raise RuntimeError(f"rig serve exited {service.returncode}: {(data / 'serve.log').read_text()[-2000:]}")
        try:
            return served.api("/api/health", timeout=2)[0] == 200
        except (OSError, urllib.error.URLError):
            return False

    served.wait_for("rig serve to answer", healthy, timeout_s=120)
    served.wait_idle()
    return served
