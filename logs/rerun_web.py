"""Rerun's web viewer (HTML + JS + Wasm) as static files, for a web app to serve from its own origin.

The rerun-sdk wheel carries the viewer either as `rerun/web_viewer.zip` or built into its binaries;
the latter are only reachable through the viewer's own HTTP server. That server binds 0.0.0.0 unless
told, so it is started here once with `--bind 127.0.0.1` on free loopback ports, its files are copied
into a cache folder (one per rerun version), and it is stopped again: nothing of Rerun's keeps
listening, and the pages are served by whoever calls `web_viewer_assets` (the rig's service).
The viewer's own index.html loads web fonts from the internet; it is not served (the service's
review page starts the viewer itself), so the viewer works offline.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import urllib.error
import urllib.request
import zipfile
from importlib import metadata
from pathlib import Path
from typing import IO

from logs.rerun_convert import LOCALHOST, rerun_command

# What the viewer needs at run time (the wasm-bindgen script and its module), plus its favicon.
VIEWER_FILES = ("re_viewer.js", "re_viewer_bg.wasm", "favicon.svg")
REQUIRED = ("re_viewer.js", "re_viewer_bg.wasm")


def rerun_version() -> str:
    return metadata.version("rerun-sdk")


def web_viewer_assets(cache_root: str | Path, timeout_s: float = 60.0) -> Path:
    """The folder holding the viewer's files for the installed rerun-sdk (made on first use)."""
    folder = Path(cache_root) / f"rerun-web-viewer-{rerun_version()}"
    if all((folder / name).is_file() for name in REQUIRED):
        return folder
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".rerun-web-", dir=folder.parent))
    try:
        archive = _packaged_archive()
        if archive is not None:
            _extract(archive, staging)
        else:
            _copy_from_viewer_server(staging, timeout_s)
        missing = [name for name in REQUIRED if not (staging / name).is_file()]
        if missing:
            raise RuntimeError(f"rerun {rerun_version()}'s web viewer has no {', '.join(missing)}")
        try:
            staging.rename(folder)
        except OSError:  # made meanwhile by another process: theirs is as good
            if not all((folder / name).is_file() for name in REQUIRED):
                raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return folder


def _packaged_archive() -> Path | None:
    from rerun.web import _packaged_assets_archive_path

    path = _packaged_assets_archive_path()
    return Path(path) if path else None


def _extract(archive: Path, into: Path) -> None:
    with zipfile.ZipFile(archive) as zf:
        for name in VIEWER_FILES:
            matches = [n for n in zf.namelist() if n.rsplit("/", 1)[-1] == name]
            if matches:
                (into / name).write_bytes(zf.read(matches[0]))


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((LOCALHOST, 0))
        return int(sock.getsockname()[1])


def _copy_from_viewer_server(into: Path, timeout_s: float) -> None:
    web_port, grpc_port = _free_port(), _free_port()
    cmd = [*rerun_command(), "--serve-web", "--bind", LOCALHOST, "--web-viewer-port", str(web_port),
           "--port", str(grpc_port)]
    with tempfile.TemporaryFile() as log:
        # its own process group: `rerun` may be a wrapper script whose child is the server
        server = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=log, stdin=subprocess.DEVNULL,
                                  start_new_session=True)
        try:
            _fetch_files(f"http://{LOCALHOST}:{web_port}/", server, log, into, timeout_s)
        finally:
            _stop_group(server)


def _stop_group(server: subprocess.Popen) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(server.pid, sig)
        except ProcessLookupError:
            break
        try:
            server.wait(timeout=10)
            os.killpg(server.pid, signal.SIGKILL)  # what the wrapper left behind, if anything
        except subprocess.TimeoutExpired:
            continue
        except ProcessLookupError:
            pass
        break


def _fetch_files(base: str, server: subprocess.Popen, log: IO[bytes], into: Path, timeout_s: float) -> None:
    _wait_until_serving(base, server, log, timeout_s)
    for name in VIEWER_FILES:
        try:
            with urllib.request.urlopen(base + name, timeout=timeout_s) as answer:
                (into / name).write_bytes(answer.read())
        except urllib.error.HTTPError:
            if name in REQUIRED:
                raise


def _wait_until_serving(base: str, server: subprocess.Popen, log: IO[bytes], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if server.poll() is not None:
            log.seek(0)
            err = log.read().decode(errors="replace").strip().splitlines()[-3:]
            raise RuntimeError(f"rerun's web viewer server exited with code {server.returncode}: {' | '.join(err)}")
        try:
            with urllib.request.urlopen(base, timeout=2):
                return
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            time.sleep(0.1)
    raise RuntimeError(f"rerun's web viewer server did not answer on {base} within {timeout_s:.0f} s")
