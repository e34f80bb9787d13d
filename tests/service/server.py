"""A real `rig serve` process on 127.0.0.1 with a free port and a temporary DATA directory (tests, bench)."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[2]
ROLES = ("viewer", "submitter", "operator", "admin")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rig(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=120, **kwargs)


def add_token(data: Path, name: str, role: str, db: str | None = None) -> str:
    """Through the command a user types (`rig serve token add`)."""
    done = rig("serve", "token", "add", name, "--role", role, "--data", str(data), *(("--db", db) if db else ()))
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def add_tokens(data: Path, roles: Sequence[str], db: str | None = None) -> dict[str, str]:
    """A token per role, named after it, in this process: the command's own calls (db_url, open_store,
    auth.add_token) with the store opened once, where a `rig serve token add` each cost a second."""
    from rig.service import auth
    from rig.service.cli import db_url
    from rig.service.store import open_store

    engine, sessions = open_store(db_url(db, str(data)))
    try:
        with sessions() as session:
            return {role: auth.add_token(session, role, role) for role in roles}
    finally:
        engine.dispose()


@dataclass
class Service:
    url: str
    data: Path
    config: Path
    process: subprocess.Popen
    tokens: dict[str, str] = field(default_factory=dict)
    args: tuple[str, ...] = ()
    popen: object = None
    uds: Path | None = None      # a service inside a network namespace listens here (reachable from outside)

    def client(self, role: str | None = "admin", timeout: float = 30.0) -> httpx.Client:
        headers = {"Authorization": f"Bearer {self.tokens[role]}"} if role else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=timeout, transport=self.transport())

    def transport(self) -> httpx.HTTPTransport | None:
        return httpx.HTTPTransport(uds=str(self.uds)) if self.uds else None

    def async_client(self, role: str = "admin", timeout: float = 30.0) -> httpx.AsyncClient:
        transport = httpx.AsyncHTTPTransport(uds=str(self.uds)) if self.uds else None
        return httpx.AsyncClient(base_url=self.url, headers={"Authorization": f"Bearer {self.tokens[role]}"},
                                 timeout=timeout, transport=transport)

    def stop(self, timeout_s: float = 30.0) -> str:
        from rig.process import stop_process

        _, err = stop_process(self.process, timeout_s)
        return err or ""

    def restart(self) -> None:
        self.process = _start(self.config, self.data, self.url.rsplit(":", 1)[1], self.args, self.popen, self.uds)

    def kill(self) -> None:
        """SIGKILL, as a crash would (its job's child gets PR_SET_PDEATHSIG's SIGTERM)."""
        self.process.kill()
        self.process.communicate(timeout=30)


def _start(config: Path, data: Path, port: str, args: Sequence[str], popen=None,
           uds: Path | None = None) -> subprocess.Popen:
    argv = [sys.executable, "-m", "rig.cli", "serve", str(config), "--data", str(data), "--port", port, *args]
    if uds is not None:
        if uds.exists():
            uds.unlink()   # a socket file left by a killed service
        argv += ["--uds", str(uds)]
    launch = popen or subprocess.Popen
    return launch(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)


def wait_ready(service: Service, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if service.process.poll() is not None:
            out, err = service.process.communicate()
            raise RuntimeError(f"rig serve ended ({service.process.returncode}): {err}")
        try:
            with service.client(None, timeout=2) as client:
                if client.get("/api/health").status_code == 200:
                    return
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise TimeoutError("rig serve did not answer /api/health")


def start_service(data: Path, config: Path, args: Sequence[str] = ("--no-rig",), popen=None,
                  roles: Sequence[str] = ROLES, uds: Path | None = None, db: str | None = None) -> Service:
    """Tokens for each role (named after it), then the service, once it answers. popen: where to start it
    (a NetNs's popen: inside a namespace, reached through the Unix socket uds). db: its --db URL."""
    tokens = add_tokens(data, roles, db)
    if db:
        args = (*args, "--db", db)
    port = str(free_port())
    service = Service(f"http://127.0.0.1:{port}", data, config, _start(config, data, port, args, popen, uds), tokens,
                      tuple(args), popen, uds)
    wait_ready(service)
    return service


def wait_job(client: httpx.Client, job_id: int, states: Sequence[str], timeout_s: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = client.get(f"/api/jobs/{job_id}").json()
        if job["state"] in states:
            return job
        time.sleep(0.1)
    rig = client.get("/api/rig").json()      # why it waited: offline, a fault, a lease
    raise TimeoutError(f"job {job_id} still {job['state']} after {timeout_s} s; the rig {rig.get('state')}, "
                       f"fault {rig.get('fault')!r}, health {rig.get('health')}")
