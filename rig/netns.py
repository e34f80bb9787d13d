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


CLONE_NEWNET = 0x40000000


def _enter_namespace(name: str) -> None:
    """Move the calling thread (only it) into the named namespace: sockets it makes from now on are there."""
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    fd = os.open(f"/var/run/netns/{name}", os.O_RDONLY)
    try:
        if libc.setns(fd, CLONE_NEWNET) != 0:
            raise NetnsUnavailable(f"setns into {name}: {os.strerror(ctypes.get_errno())}")
    finally:
        os.close(fd)


class PortForward:
    """A TCP port inside a namespace, reachable at 127.0.0.1:`port` of the caller's namespace.

    The namespace keeps its own loopback (a service inside it binds 127.0.0.1 there); a client outside
    (a browser in the default namespace) connects here and each connection is relayed to
    127.0.0.1:`target_port` in the namespace. The inner sockets are made by one thread that setns()
    moved into the namespace; nothing else of the process changes namespace. Close to stop.
    """

    def __init__(self, ns: NetNs, target_port: int, host: str = "127.0.0.1") -> None:
        import queue
        import socket
        import threading

        self._socket, self._threading, self._queue = socket, threading, queue
        self.target_port = target_port
        self._listener = socket.create_server((host, 0))
        self.port: int = self._listener.getsockname()[1]
        self._requests: queue.Queue = queue.Queue()
        self._closed = threading.Event()
        self._open: set = set()
        self._lock = threading.Lock()
        ready: queue.Queue = queue.Queue()
        threading.Thread(target=self._connector, args=(ns.name, ready), daemon=True, name="netns-connector").start()
        error = ready.get(timeout=10)
        if error is not None:
            self._listener.close()
            raise error
        threading.Thread(target=self._accept, daemon=True, name="netns-accept").start()

    def _connector(self, name: str, ready: Any) -> None:
        try:
            _enter_namespace(name)
        except Exception as error:  # reported to the constructor
            ready.put(error)
            return
        ready.put(None)
        while not self._closed.is_set():
            answer = self._requests.get()
            if answer is None:
                return
            try:
                answer.put(self._socket.create_connection(("127.0.0.1", self.target_port), timeout=10))
            except OSError as error:
                answer.put(error)

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                outer, _ = self._listener.accept()
            except OSError:
                return
            answer: Any = self._queue.Queue()
            self._requests.put(answer)
            inner = answer.get()
            if isinstance(inner, OSError):
                outer.close()
                continue
            inner.settimeout(None)
            with self._lock:
                self._open.update((outer, inner))
            for src, dst in ((outer, inner), (inner, outer)):
                self._threading.Thread(target=self._pump, args=(src, dst), daemon=True).start()

    def _pump(self, src: Any, dst: Any) -> None:
        try:
            while chunk := src.recv(65536):
                dst.sendall(chunk)
        except OSError:
            pass
        finally:
            for sock in (src, dst):
                try:
                    sock.shutdown(self._socket.SHUT_RDWR)
                except OSError:
                    pass

    def close(self) -> None:
        self._closed.set()
        self._requests.put(None)
        self._listener.close()
        with self._lock:
            for sock in self._open:
                sock.close()
            self._open.clear()

    def __enter__(self) -> PortForward:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
