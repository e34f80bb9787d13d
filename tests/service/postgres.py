"""A private PostgreSQL cluster for one test: Debian's server binaries, a Unix socket only (no TCP port),
trust authentication for its one role, removed at the end. Root cannot run the server: as root it runs
as the `postgres` user Debian's package makes."""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def server_binaries() -> Path | None:
    """Debian's /usr/lib/postgresql/VERSION/bin (newest), or None (tools/install-system-deps installs it)."""
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=lambda p: int(Path(p).parts[4]))
    return Path(found[-1]).parent if found else None


def unavailable_reason() -> str | None:
    if server_binaries() is None:
        return "no PostgreSQL server (Debian's postgresql: tools/install-system-deps)"
    try:
        import psycopg  # noqa: F401
    except ImportError:
        return "no psycopg (pip install -e '.[dev]')"
    if os.geteuid() == 0:
        try:
            pwd.getpwnam("postgres")
        except KeyError:
            return "root, and no `postgres` user to run the server as"
    return None


@contextmanager
def postgres_cluster() -> Iterator[str]:
    """Yields a SQLAlchemy URL (postgresql+psycopg) of an empty database `rig` owned by role `rig`."""
    bindir = server_binaries()
    assert bindir is not None
    home = Path(tempfile.mkdtemp(prefix="rig-pg-"))   # short: a socket path has at most 107 bytes
    data, socket_dir = home / "data", home / "sock"
    socket_dir.mkdir()
    as_user: list[str] = []
    if os.geteuid() == 0:
        user = pwd.getpwnam("postgres")
        for path in (home, socket_dir):
            os.chown(path, user.pw_uid, user.pw_gid)
        as_user = ["runuser", "-u", "postgres", "--"]

    def run(*argv: str) -> None:
        done = subprocess.run([*as_user, *argv], capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, f"{argv[0]}: {done.stdout}{done.stderr}"

    started = False
    try:
        run(str(bindir / "initdb"), "-D", str(data), "-U", "rig", "--auth=trust", "-E", "UTF8", "--no-sync")
        options = f"-k {socket_dir} -c listen_addresses='' -c fsync=off -c full_page_writes=off"
        run(str(bindir / "pg_ctl"), "-D", str(data), "-o", options, "-l", str(home / "server.log"), "-w", "start")
        started = True
        run(str(bindir / "createdb"), "-h", str(socket_dir), "-U", "rig", "rig")
        yield f"postgresql+psycopg://rig@/rig?host={socket_dir}"
    finally:
        if started:
            subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop"],
                           capture_output=True, timeout=60)
        shutil.rmtree(home, ignore_errors=True)
