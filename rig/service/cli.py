"""`rig serve CONFIG ...` and `rig serve token add|list|revoke ...`."""

from __future__ import annotations

import argparse
import fcntl
import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import IO

from rig.config import ConfigError

DEFAULT_PORT = 8750
LOOPBACK = ("127.0.0.1", "::1", "localhost")


class AlreadyServed(ConfigError):
    """Another `rig serve` holds this database or this bus (one line)."""


def add_command(sub) -> None:
    p = sub.add_parser("serve", help="the rig as a service: jobs, history, live data over HTTP (rig serve token: tokens)",
                       description="rig serve CONFIG [--db URL] [--data DIR] [--host H] [--port P] "
                                   "[--workers N | --scheduler tcp://HOST:PORT] [--certfile F --keyfile F]; "
                                   "rig serve token add NAME --role viewer|submitter|operator|admin | list | "
                                   "revoke NAME [--db URL] [--data DIR]")
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="print the traceback of an internal error")
    p.add_argument("config", help="rig config (YAML) of the rig this service owns, or `token`")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="options (see the description)")
    p.set_defaults(handler=serve_command)


def _store_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--db", metavar="URL", help="SQLAlchemy URL (default: sqlite in DATA/rig.db), e.g. "
                                               "postgresql+psycopg://rig@db/rig")
    p.add_argument("--data", metavar="DIR", default="runs", help="jobs' files and the default database (default runs/)")


def serve_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rig serve")
    p.add_argument("config")
    _store_options(p)
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT)
    p.add_argument("--workers", type=int, default=0, metavar="N", help="sim work on a Dask LocalCluster of N workers")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="sim work on a running Dask scheduler")
    p.add_argument("--uds", metavar="PATH", help="listen on this Unix socket instead of host:port (a service in a "
                                                 "network namespace reached from outside it; a reverse proxy)")
    p.add_argument("--certfile", help="TLS certificate (PEM), with --keyfile")
    p.add_argument("--keyfile", help="TLS key (PEM)")
    p.add_argument("--health-every", type=float, default=300.0, metavar="S", help="health check period (default 300 s; every 10 s while a device is missing)")
    p.add_argument("--confirm-timeout", type=float, default=300.0, metavar="S",
                   help="a commissioning question nobody answers within S seconds cancels the job (default 300)")
    p.add_argument("--no-rig", action="store_true",
                   help="no rig attached: simulation and emulator jobs run, rig jobs wait (the bus is never opened)")
    return p


def token_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rig serve token")
    verbs = p.add_subparsers(dest="verb", required=True)
    add = verbs.add_parser("add", help="make a token (printed once; only its hash is kept)")
    add.add_argument("name")
    add.add_argument("--role", required=True, choices=("viewer", "submitter", "operator", "admin"))
    _store_options(add)
    listing = verbs.add_parser("list", help="the tokens' names and roles (never the tokens)")
    _store_options(listing)
    revoke = verbs.add_parser("revoke", help="revoke a token by name")
    revoke.add_argument("name")
    _store_options(revoke)
    return p


def db_url(db: str | None, data: str) -> str:
    from rig.service.store import sqlite_url

    if db:
        return db
    data_dir = Path(data)
    try:
        data_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--data: {data}: {exc.strerror}") from None
    return sqlite_url(data_dir)


def serve_command(args: argparse.Namespace) -> int:
    if args.config == "token":
        return token_command(token_parser().parse_args(args.rest))
    return serve(serve_parser().parse_args([args.config, *args.rest]))


def token_command(args: argparse.Namespace) -> int:
    from rig.service import auth
    from rig.service.store import open_store

    _, sessions = open_store(db_url(args.db, args.data))
    with sessions() as session:
        try:
            if args.verb == "add":
                token = auth.add_token(session, args.name, args.role)
                print(token)
                print(f"token {args.name} ({args.role}) added; it is shown only now", file=sys.stderr)
            elif args.verb == "list":
                for row in auth.list_tokens(session):
                    state = f"revoked {row.revoked_at:%Y-%m-%d %H:%M}" if row.revoked_at else "active"
                    print(f"{row.name:<30} {row.role:<10} {state}")
            else:
                auth.revoke_token(session, args.name)
                print(f"token {args.name} revoked", file=sys.stderr)
        except auth.TokenError as exc:
            raise ConfigError(str(exc)) from None
    return 0


def serve(args: argparse.Namespace) -> int:
    import uvicorn

    from rig.config import check_duration, load_config

    check_duration(args.health_every, "--health-every")       # nan, inf, 0 or negative: one line, exit 2
    check_duration(args.confirm_timeout, "--confirm-timeout")
    from rig.service.app import create_app
    from rig.service.runner import service_cpus
    from rig.service.scheduler import Settings

    config_path = Path(args.config).resolve()
    config = load_config(config_path)   # a config that would not load refuses the service, one line
    if args.workers < 0:
        raise ConfigError(f"--workers: must be >= 0, got {args.workers}")
    if args.workers and args.scheduler:
        raise ConfigError("--workers and --scheduler: give one (a LocalCluster, or a running scheduler)")
    if bool(args.certfile) != bool(args.keyfile):
        raise ConfigError("--certfile and --keyfile: give both (TLS) or neither")
    data_dir = Path(args.data).resolve()
    url = db_url(args.db, args.data)
    locks = [hold_lock(_db_lock_path(url, data_dir), f"the database {_shown(url)}")]
    if not args.no_rig:   # --no-rig never opens the bus: it is no master of it
        locks.append(hold_lock(_bus_lock_path(config.can.bus_kwargs()), f"the bus {_bus_line(config.can.bus_kwargs())}"))
    if args.host not in LOOPBACK and not args.certfile and not args.uds:
        print(f"rig serve: warning: listening on {args.host} without TLS: tokens cross the network in clear "
              "(give --certfile/--keyfile)", file=sys.stderr)
    everywhere = os.sched_getaffinity(0)
    own = service_cpus(config.loop.realtime, everywhere)
    if own != everywhere:   # before any thread starts: they all inherit it; the jobs get every CPU back
        os.sched_setaffinity(0, own)
    settings = Settings(config_path=config_path, data_dir=data_dir, workdir=Path.cwd(),
                        health_every_s=args.health_every, confirm_timeout_s=args.confirm_timeout,
                        health_checks=not args.no_rig, workers=args.workers,
                        scheduler_address=args.scheduler,
                        child_cpus=frozenset(everywhere) if own != everywhere else None)
    app = create_app(settings, url)
    scheme = "https" if args.certfile else "http"
    where = f"unix:{args.uds}" if args.uds else f"{scheme}://{args.host}:{args.port}"
    print(f"rig serve: {config_path.name} on {where} (data {data_dir}, db {_shown(url)})", file=sys.stderr, flush=True)
    server = uvicorn.Server(uvicorn.Config(app, host=args.host, port=args.port, uds=args.uds, log_level="warning",
                                           access_log=False, ssl_certfile=args.certfile, ssl_keyfile=args.keyfile))
    try:
        server.run()
    finally:
        for lock in locks:
            lock.close()
    return 0 if server.started else 2


def hold_lock(path: Path, what: str) -> IO:
    """An exclusive lock held while this process lives (the kernel drops it if we are killed)."""
    handle = open(path, "a+")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise AlreadyServed(f"{what} is already served by {holder}; one rig serve per database and per bus") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"rig serve pid {os.getpid()}")
    handle.flush()
    return handle


def _db_lock_path(url: str, data_dir: Path) -> Path:
    if url.startswith("sqlite:///"):
        return Path(url.removeprefix("sqlite:///") + ".lock")
    return Path(tempfile.gettempdir()) / f"rig-serve-db-{hashlib.sha256(url.encode()).hexdigest()[:16]}.lock"


def _bus_lock_path(bus: dict) -> Path:
    """One lock per bus on this machine; udp_multicast buses in different network namespaces are different buses."""
    try:
        namespace = os.stat("/proc/self/ns/net").st_ino
    except OSError:
        namespace = 0
    key = json.dumps({"bus": bus, "netns": namespace}, sort_keys=True, default=str)
    return Path(tempfile.gettempdir()) / f"rig-serve-bus-{hashlib.sha256(key.encode()).hexdigest()[:16]}.lock"


def _bus_line(bus: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in bus.items() if k in ("interface", "channel")) or "default"


def _shown(url: str) -> str:
    """The URL without a password (it goes to the terminal)."""
    from sqlalchemy.engine import make_url

    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # noqa: BLE001 - only for display
        return "the given URL"
