"""A private network namespace for python-can's udp_multicast transport.

Where the kernel has no SocketCAN, `rig test --target emulator` and the system
tests run the emulator and the rig as separate processes talking udp_multicast. Multicast must never leave the
machine, so every such process runs inside a fresh network namespace whose only
interface is its own loopback: `lo` up, multicast on, and a route for
224.0.0.0/4 (IPv4 multicast) through it. Use the IPv4 group (UDP_CHANNEL):
python-can's default IPv6 group fails there (ENODEV joining without a route,
and no delivery on lo with one).

    with network_namespace() as ns:
        peer = ns.popen([sys.executable, "-m", "rig.cli", "emulate", ...])

The namespace and the processes started through it are removed afterwards
(only those). Needs root and iproute2; `unavailable_reason()` says why not.
"""

from __future__ import annotations

import os
import secrets
import shutil
import subprocess
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

UDP_CHANNEL = "239.74.163.2"  # python-can's UdpMulticastBus.DEFAULT_GROUP_IPv4
UDP_CAN_SETTINGS = {"interface": "udp_multicast", "channel": UDP_CHANNEL}


class NetnsUnavailable(RuntimeError):
    """The namespace cannot be made here (reason in the message)."""


def unavailable_reason() -> str | None:
    """Why a namespace cannot be made here, or None when it can be tried."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        return "needs root to create a network namespace (ip netns add)"
    if shutil.which("ip") is None:
        return "iproute2's `ip` command is not installed"
    return None


def _ip(*args: str) -> None:
    result = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if result.returncode != 0:
        raise NetnsUnavailable(f"`ip {' '.join(args)}` failed: {result.stderr.strip() or result.returncode}")


class NetNs:
    """A namespace by name; popen/run start commands inside it (`ip netns exec NAME ...`)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.processes: list[subprocess.Popen] = []

    def command(self, argv: Sequence[str]) -> list[str]:
        return ["ip", "netns", "exec", self.name, *argv]

    def popen(self, argv: Sequence[str], **kwargs: Any) -> subprocess.Popen:
        process = subprocess.Popen(self.command(argv), **kwargs)
        self.processes.append(process)
        return process

    __call__ = popen

    def run(self, argv: Sequence[str], timeout: float = 60.0, **kwargs: Any) -> subprocess.CompletedProcess:
        kwargs.setdefault("capture_output", True)
        kwargs.setdefault("text", True)
        return subprocess.run(self.command(argv), timeout=timeout, **kwargs)

    def stop_processes(self, grace_s: float = 3.0) -> None:
        """Terminate (then kill) what popen started and is still running; nothing else."""
        for process in self.processes:
            if process.poll() is None:
                process.terminate()
        for process in self.processes:
            try:
                process.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=grace_s)


@contextmanager
def network_namespace(prefix: str = "hilrig") -> Iterator[NetNs]:
    """A uniquely named namespace with multicast on its loopback, deleted on exit."""
    reason = unavailable_reason()
    if reason:
        raise NetnsUnavailable(reason)
    name = f"{prefix}-{os.getpid()}-{secrets.token_hex(3)}"
    _ip("netns", "add", name)
    ns = NetNs(name)
    try:
        _ip("-n", name, "link", "set", "lo", "up")
        _ip("-n", name, "link", "set", "lo", "multicast", "on")
        _ip("-n", name, "route", "add", "224.0.0.0/4", "dev", "lo")
        yield ns
    finally:
        ns.stop_processes()
        subprocess.run(["ip", "netns", "delete", name], capture_output=True, timeout=30)
