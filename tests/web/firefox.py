"""Debian's Firefox ESR driven over WebDriver BiDi, the protocol Firefox speaks itself (no geckodriver).

Playwright drives Chromium here; its Firefox over BiDi (`channel="moz-firefox"`) needs BiDi commands this
ESR does not have yet (`emulation.setMediaFeaturesOverride` on every new page), and its own Firefox build
is a download that cannot work here. What the pages' Firefox checks need is small: navigate, evaluate,
a screenshot and the console's errors; this is that, over one WebSocket.
"""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
import tempfile
import threading
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

FIREFOX = "/usr/bin/firefox-esr"
_LISTENING = re.compile(r"WebDriver BiDi listening on (ws://\S+)")


def unavailable_reason() -> str | None:
    try:
        import websockets.sync.client  # noqa: F401
    except ImportError:
        return "the python package websockets is not installed (pip install -e '.[dev]')"
    if not Path(FIREFOX).exists():
        return "Debian's firefox-esr is not installed (tools/install-system-deps)"
    return None


class BiDiError(RuntimeError):
    pass


class Firefox:
    """One headless Firefox and its BiDi session; `context` is its one tab."""

    def __init__(self, width: int = 1400, height: int = 1800, timeout_s: float = 60.0) -> None:
        from websockets.sync.client import connect

        self.profile = tempfile.mkdtemp(prefix="rig-firefox-")
        self.process = subprocess.Popen(
            [FIREFOX, "--headless", "--no-remote", "--profile", self.profile, "--remote-debugging-port", "0",
             "--width", str(width), "--height", str(height)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        url = self._listening(timeout_s)
        self._closing = ExitStack()
        self.socket = self._closing.enter_context(connect(url.rstrip("/") + "/session", max_size=None,
                                                          open_timeout=timeout_s))
        self._next_id = 0
        self._lock = threading.Lock()
        self.errors: list[str] = []            # the console's errors and uncaught exceptions, as they came
        self.send("session.new", {"capabilities": {"alwaysMatch": {"acceptInsecureCerts": True}}})
        self.send("session.subscribe", {"events": ["log.entryAdded"]})
        contexts = self.send("browsingContext.getTree", {})["contexts"]
        self.context = contexts[0]["context"]

    def _listening(self, timeout_s: float) -> str:
        assert self.process.stderr is not None
        deadline = time.monotonic() + timeout_s
        lines: list[str] = []
        while time.monotonic() < deadline:
            line = self.process.stderr.readline()
            if not line:
                break
            lines.append(line)
            found = _LISTENING.search(line)
            if found:
                threading.Thread(target=self._drain, daemon=True).start()
                return found.group(1)
        raise BiDiError(f"firefox did not open its BiDi port: {''.join(lines)[-2000:]}")

    def _drain(self) -> None:
        assert self.process.stderr is not None
        for _ in self.process.stderr:
            pass

    def send(self, method: str, params: dict[str, Any], timeout_s: float = 120.0) -> dict[str, Any]:
        """One command and its result; events that arrive meanwhile are kept (the console's errors)."""
        with self._lock:
            self._next_id += 1
            command_id = self._next_id
            self.socket.send(json.dumps({"id": command_id, "method": method, "params": params}))
            deadline = time.monotonic() + timeout_s
            while True:
                message = json.loads(self.socket.recv(timeout=max(0.1, deadline - time.monotonic())))
                if message.get("type") == "event":
                    self._event(message)
                    continue
                if message.get("id") != command_id:
                    continue
                if message.get("type") == "error":
                    raise BiDiError(f"{method}: {message.get('error')}: {message.get('message')}")
                return message["result"]

    def _event(self, message: dict[str, Any]) -> None:
        if message.get("method") == "log.entryAdded":
            entry = message["params"]
            if entry.get("level") == "error":
                self.errors.append(str(entry.get("text")))

    def goto(self, url: str) -> None:
        self.send("browsingContext.navigate", {"context": self.context, "url": url, "wait": "complete"})

    def evaluate(self, expression: str) -> Any:
        """The expression's value (awaited when it is a promise) as plain JSON-like Python."""
        result = self.send("script.evaluate", {"expression": expression, "target": {"context": self.context},
                                                "awaitPromise": True, "resultOwnership": "none"})
        if result.get("type") == "exception":
            raise BiDiError(f"{expression[:80]}: {result['exceptionDetails'].get('text')}")
        return _plain(result["result"])

    def wait_for(self, expression: str, timeout_s: float = 120.0) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value:
                return value
            time.sleep(0.1)
        raise TimeoutError(f"not true within {timeout_s:.0f} s: {expression}")

    def screenshot(self) -> bytes:
        shot = self.send("browsingContext.captureScreenshot", {"context": self.context, "origin": "document"})
        return base64.b64decode(shot["data"])

    def close(self) -> None:
        try:
            self.send("browser.close", {}, timeout_s=10)
        except Exception:  # noqa: BLE001 - it may be gone already; the process is ended below either way
            pass
        try:
            self._closing.close()
        finally:
            try:
                self.process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
            shutil.rmtree(self.profile, ignore_errors=True)


def _plain(value: dict[str, Any]) -> Any:
    """A BiDi remote value as Python (the types a page's dataset, strings and lists give)."""
    kind = value.get("type")
    if kind in ("undefined", "null"):
        return None
    if kind in ("string", "boolean"):
        return value["value"]
    if kind == "number":
        number = value["value"]
        return float("nan") if number == "NaN" else number
    if kind == "array":
        return [_plain(v) for v in value.get("value", [])]
    if kind == "object":
        return {k if isinstance(k, str) else _plain(k): _plain(v) for k, v in value.get("value", [])}
    return value.get("value")
