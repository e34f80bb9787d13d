"""rig.netns.PortForward: a port inside a namespace reached from the default one at 127.0.0.1, and only so."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request

import pytest

from rig.netns import NetNs, PortForward

pytestmark = [pytest.mark.system, pytest.mark.netns]

INNER_PORT = 8123
SERVER = f"""
import http.server, socketserver
class Handler(http.server.BaseHTTPRequestHandler):
    def do_GET(self):
        body = ("inside " + self.path).encode()
        self.send_response(200); self.send_header("Content-Length", str(len(body))); self.end_headers()
        self.wfile.write(body)
    def log_message(self, *args): pass
socketserver.ThreadingTCPServer.allow_reuse_address = True
socketserver.ThreadingTCPServer(("127.0.0.1", {INNER_PORT}), Handler).serve_forever()
"""


def _wait_inside(ns: NetNs) -> None:
    probe = f"import socket; socket.create_connection(('127.0.0.1', {INNER_PORT}), timeout=1)"
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if ns.run([sys.executable, "-c", probe], timeout=30).returncode == 0:
            return
        time.sleep(0.2)
    raise TimeoutError("the server inside the namespace did not listen")


def test_requests_reach_the_namespace_s_loopback_and_the_port_stays_private(netns: NetNs) -> None:
    netns.popen([sys.executable, "-c", SERVER], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _wait_inside(netns)
    with pytest.raises(OSError):   # the namespace's loopback is not ours
        socket.create_connection(("127.0.0.1", INNER_PORT), timeout=1).close()
    with PortForward(netns, INNER_PORT) as forward:
        results: list[str] = []

        def fetch(i: int) -> None:
            with urllib.request.urlopen(f"http://127.0.0.1:{forward.port}/{i}", timeout=30) as answer:
                results.append(answer.read().decode())

        threads = [threading.Thread(target=fetch, args=(i,)) for i in range(8)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=60)
        assert sorted(results) == sorted(f"inside /{i}" for i in range(8))
        port = forward.port
    with pytest.raises((urllib.error.URLError, OSError)):   # closed: nothing listens any more
        urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2)


def test_a_port_nobody_listens_on_inside_closes_the_connection(netns: NetNs) -> None:
    with PortForward(netns, INNER_PORT + 1) as forward:
        with pytest.raises((urllib.error.URLError, ConnectionError, OSError)):
            urllib.request.urlopen(f"http://127.0.0.1:{forward.port}/", timeout=10)
