"""`rig serve`'s figures (issue #19), each in one sitting on this (shared, noisy) machine:

1. cancel / e-stop: POST -> the valve's disable frame seen on the bus by a monitor, and POST -> the
   answer (which must come after the frame), p50/p99 over --tries (emulator + service in a namespace);
2. the API under load: --clients concurrent clients for --seconds on GET /api/rig and GET /api/jobs
   (loopback, `rig serve --no-rig`): p50/p99 latency and errors;
3. one page of a --history-job history on SQLite (GET /api/jobs, newest first; a deep cursor; a filter);
4. the loop undisturbed: lateness p99 and p99.9 of a run job under the service with 5 live-stream
   clients and 20 pollers at 10 Hz, divided by the same run as a plain `rig run`, alternated --pairs times;
5. (--only web, issue #20) the live view's cost: 10 browser tabs on the rig page during a run (bench/web.py).

    .venv/bin/python -m bench.service [--tries 20] [--clients 50] [--seconds 30] [--history-jobs 100000] [--pairs 3]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as dt
import itertools
import tempfile
import threading
import time
import urllib.parse
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np

from logs.reader import read_run
from logs.record import LoopState
from rig.netns import network_namespace
from tests.service.rig_service import rig_service, wait_rig_state
from tests.service.server import ROOT, start_service, wait_job
from tests.system.rig_processes import run_rig

ENDED = ("succeeded", "failed", "error", "cancelled", "interrupted", "expired")
STAGES = ("POST -> the service's first look", "first look -> signal sent", "signal -> disable frame",
          "frame -> child says safe", "child says safe -> answer")


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.array(values), q)) if values else float("nan")


def ms(value: float) -> str:
    return f"{value * 1e3:8.2f}"


class _StopFigures:
    def __init__(self) -> None:
        self.to_frame: list[float] = []
        self.to_answer: list[float] = []
        self.stages: dict[str, list[float]] = {k: [] for k in STAGES}
        self.late_answers = 0

    def print(self, title: str) -> None:
        print(title)
        print(f"{'':<34}{'p50 ms':>8}{'p99 ms':>9}{'max ms':>9}")
        print(f"{'POST -> disable frame on the bus':<34}{ms(pct(self.to_frame, 50))} {ms(pct(self.to_frame, 99))} "
              f"{ms(max(self.to_frame, default=float('nan')))}")
        print(f"{'POST -> answer':<34}{ms(pct(self.to_answer, 50))} {ms(pct(self.to_answer, 99))} "
              f"{ms(max(self.to_answer, default=float('nan')))}")
        print(f"answers that came before the frame: {self.late_answers} (must be 0); goal p99 <= 20 ms")
        print("where the time goes (consecutive stages; the frame's time is the monitor's kernel receive stamp):")
        for name, values in self.stages.items():
            print(f"  {name:<32}{ms(pct(values, 50))} {ms(pct(values, 99))} {ms(max(values, default=float('nan')))}")


def estop_latency(tries: int) -> None:
    figures = _StopFigures()
    not_stopped: list[str] = []
    with tempfile.TemporaryDirectory() as tmp, network_namespace() as ns, \
            rig_service(ns, Path(tmp)) as (service, monitor):
        operator = service.client("operator")
        for i in range(tries):
            wait_rig_state(service, ("idle",))
            before = time.time()
            job = operator.post("/api/jobs", json={"kind": "run", "duration_s": 30}).json()
            monitor.wait_enabled_after(before)
            time.sleep(0.5)
            asked = time.time()
            if i % 2:
                answer = operator.post("/api/rig/estop")
            else:
                answer = operator.post(f"/api/jobs/{job['id']}/cancel")
            answered = time.time()
            safe = monitor.safe_after(asked, timeout_s=5)
            if answer.status_code != 200 or safe is None:   # the run had ended by itself (a trip): say why, go on
                ended = wait_job(operator, job["id"], ENDED)
                not_stopped.append(f"try {i}: answer {answer.status_code}, job {ended['state']}: {ended.get('reason')}")
                operator.post("/api/rig/clear")
                continue
            figures.to_frame.append(safe - asked)
            figures.to_answer.append(answered - asked)
            timing = answer.json()["timing"][0]
            said = answer.json()
            marks = (asked, said["arrived_at"], timing["signalled_at"], safe, timing["safe_at"], answered)
            for name, (a, b) in zip(STAGES, itertools.pairwise(marks), strict=True):
                figures.stages[name].append(b - a)
            figures.late_answers += safe > answered
            wait_job(operator, job["id"], ENDED)
            if i % 2:
                operator.post("/api/rig/clear")
    print(f"\n1. cancel / e-stop ({tries} tries, alternating; run jobs against rig emulate in a namespace)")
    for line in not_stopped:
        print(f"  not measured, the run had ended before the stop: {line}")
    figures.print(f"{len(figures.to_frame)} tries measured")


class _LeanConnection:
    """GETs on one keep-alive HTTP/1.1 connection in a few lines of asyncio. Measured here, sequential GETs
    of /api/rig: httpx's AsyncClient spends 1.05 ms of CPU per request, these 0.12-0.14 ms; the service
    answers in about 0.3 ms. On the service's own two CPUs httpx's clients measure themselves as much as
    it. Any answer without a Content-Length, or a broken connection, counts as an error (and reconnects)."""

    def __init__(self, url: str, token: str) -> None:
        parts = urllib.parse.urlsplit(url)
        self.host, self.port = parts.hostname or "127.0.0.1", parts.port or 80
        self.token = token
        self.streams: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = None

    async def get(self, path: str) -> int:
        try:
            if self.streams is None:
                self.streams = await asyncio.open_connection(self.host, self.port)
            reader, writer = self.streams
            writer.write(f"GET {path} HTTP/1.1\r\nHost: {self.host}\r\nAuthorization: Bearer {self.token}\r\n\r\n"
                         .encode())
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 30)
            lines = head.decode("latin-1").split("\r\n")
            fields = dict(line.lower().split(": ", 1) for line in lines[1:] if ": " in line)
            await reader.readexactly(int(fields["content-length"]))
            return int(lines[0].split(" ", 2)[1])
        except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError,
                KeyError, ValueError):
            await self.close()
            return 0

    async def close(self) -> None:
        if self.streams is not None:
            self.streams[1].close()
            self.streams = None


async def _hammer(url: str, token: str, clients: int, seconds: float, rate_hz: float | None = None,
                  lean: bool = False) -> dict[str, tuple[list[float], int]]:
    """Each client GETs its path in a loop: as fast as it can (rate_hz None: the service's throughput sets the
    latency), or rate_hz times a second on its own schedule (a slot missed is skipped, never made up).
    lean: each client on its own _LeanConnection instead of one shared httpx client."""
    results: dict[str, tuple[list[float], int]] = {"/api/rig": ([], 0), "/api/jobs": ([], 0)}
    deadline = time.monotonic() + seconds
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=30,
                                 limits=limits) as shared:
        async def httpx_get(path: str) -> int:
            try:
                return (await shared.get(path)).status_code
            except httpx.HTTPError:
                return 0

        async def one(index: int) -> None:
            path = "/api/rig" if index % 2 == 0 else "/api/jobs"
            own = _LeanConnection(url, token) if lean else None
            get = own.get if own is not None else httpx_get
            times, errors = results[path]
            period = 1.0 / rate_hz if rate_hz else 0.0
            next_at = time.monotonic() + period * index / clients     # spread over the period
            while time.monotonic() < deadline:
                if period:
                    await asyncio.sleep(max(0.0, next_at - time.monotonic()))
                    next_at += period * max(1, int((time.monotonic() - next_at) / period) + 1)
                started = time.perf_counter()
                ok = await get(path) == 200
                times.append(time.perf_counter() - started)
                if not ok:
                    results[path] = (times, results[path][1] + 1)
            if own is not None:
                await own.close()

        await asyncio.gather(*(one(i) for i in range(clients)))
    return results


def _hammer_in_process(args: tuple) -> dict[str, tuple[list[float], int]]:
    return asyncio.run(_hammer(*args))


def _hammer_from(processes: int, url: str, token: str, clients: int, seconds: float,
                 rate_hz: float | None, lean: bool) -> dict[str, tuple[list[float], int]]:
    """The clients spread over processes: one asyncio process of 50 httpx connections is itself CPU-bound
    (measured: 100 % of a CPU while the service used 40 %), and would measure itself."""
    import multiprocessing

    share = [clients // processes + (i < clients % processes) for i in range(processes)]
    with multiprocessing.get_context("spawn").Pool(processes) as pool:
        parts = pool.map(_hammer_in_process, [(url, token, n, seconds, rate_hz, lean) for n in share if n])
    merged: dict[str, tuple[list[float], int]] = {}
    for part in parts:
        for path, (times, errors) in part.items():
            had, failed = merged.get(path, ([], 0))
            merged[path] = (had + times, failed + errors)
    return merged


@contextlib.contextmanager
def _committing(service, rate_hz: float) -> Iterator[None]:
    """A lease taken and renewed rate_hz times a second (a commit each) for the block; released after."""
    if not rate_hz:
        yield
        return
    stop = threading.Event()

    def renew() -> None:
        with service.client("operator") as operator:
            while not stop.wait(1.0 / rate_hz):
                operator.post("/api/rig/lease/renew", json={"ttl_s": 60})

    with service.client("operator") as operator:
        assert operator.post("/api/rig/lease", json={"ttl_s": 60}).status_code == 201
    writer = threading.Thread(target=renew, daemon=True)
    writer.start()
    try:
        yield
    finally:
        stop.set()
        writer.join(10)
        with service.client("operator") as operator:
            operator.delete("/api/rig/lease")


def api_under_load(clients: int, seconds: float, processes: int = 5) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        service = start_service(Path(tmp) / "data", ROOT / "configs" / "paper.yaml")
        try:
            with service.client("operator") as operator:   # a history to page through, a queue to count
                for _ in range(20):
                    operator.post("/api/jobs", json={"kind": "run", "duration_s": 1})
            modes = {}
            # The rig page polls at 1 Hz; 5x that; as fast as they can. The service answers a poll from memory
            # until the next commit (rig.service.reads): the last mode commits 20 times a second beside it
            # (a lease renewed), each commit making the next poll of each kind read the database again.
            for rate, commits_hz in ((1.0, 0.0), (5.0, 0.0), (None, 0.0), (5.0, 20.0)):
                for lean in (False, True):    # both clients in each mode, one after the other
                    with _committing(service, commits_hz):
                        modes[(rate, commits_hz, lean)] = _hammer_from(
                            processes, service.url, service.tokens["viewer"], clients, seconds, rate, lean)
        finally:
            service.stop()
    print(f"\n2. API under load: {clients} concurrent clients for {seconds:g} s each way on loopback "
          f"(rig serve --no-rig; the clients in {processes} asyncio processes on the same CPUs; httpx clients, "
          "then lean ones: one keep-alive connection each, a few lines of asyncio)")
    print(f"{'clients poll':<28}{'client':<8}{'path':<12}{'requests':>10}{'req/s':>8}{'p50 ms':>9}{'p99 ms':>9}"
          f"{'errors':>8}")
    for (rate, commits_hz, lean), results in modes.items():
        label = (f"at {rate:g} Hz each" if rate else "flat out") + (f", {commits_hz:g} commits/s" if commits_hz else "")
        for path, (times, errors) in results.items():
            print(f"{label:<28}{'lean' if lean else 'httpx':<8}{path:<12}{len(times):>10}{len(times) / seconds:>8.0f}"
                  f"{ms(pct(times, 50))} {ms(pct(times, 99))}{errors:>8}")
    print("goal p99 <= 50 ms, no errors (flat out, the latency is clients / throughput by construction)")


def history_page(jobs: int) -> None:
    from rig.service.store import Job, open_store

    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data"
        data.mkdir()
        _, sessions = open_store(f"sqlite:///{data / 'rig.db'}")
        start = dt.datetime(2026, 1, 1)
        with sessions() as session:
            session.execute(Job.__table__.insert(), [
                {"kind": ("run", "test", "simulate")[i % 3], "state": "succeeded", "priority": 0, "moves_rig": i % 3 == 0,
                 "owner": "ci", "submitted_at": start + dt.timedelta(seconds=i), "request": {"kind": "run"},
                 "config_name": "configs/paper.yaml", "config_yaml": "", "version": "bench",
                 "summary": {"max_abs_error_m": 1e-3 + i * 1e-9}} for i in range(jobs)])
            session.commit()
        service = start_service(data, ROOT / "configs" / "paper.yaml")
        try:
            rows = []
            with service.client("viewer") as client:
                for label, params in (("newest 50", {}), ("deep cursor", {"cursor": jobs // 2}),
                                      ("kind=test", {"kind": "test"}),
                                      ("since+until", {"since": "2026-01-01T10:00:00", "until": "2026-01-01T12:00:00"})):
                    times = []
                    for limit in range(40, 61):   # 21 pages that differ: each one read (a page asked again is
                        started = time.perf_counter()   # answered from memory until the next commit)
                        answer = client.get("/api/jobs", params={**params, "limit": limit})
                        times.append(time.perf_counter() - started)
                        assert answer.status_code == 200 and len(answer.json()["jobs"]) == limit
                    rows.append((label, times))
        finally:
            service.stop()
    print(f"\n3. one page of a {jobs}-job history on SQLite (21 pages each, 40-60 jobs, each read; HTTP included)")
    print(f"{'page':<14}{'p50 ms':>9}{'max ms':>9}")
    for label, times in rows:
        print(f"{label:<14}{ms(pct(times, 50))} {ms(max(times))}")
    print("goal <= 100 ms")


def _lateness(log: Path) -> tuple[float, float]:
    cycles = read_run(log).cycles
    tracking = cycles["state"] == int(LoopState.RUN)
    lateness = cycles["lateness_s"][tracking]
    return float(np.percentile(lateness, 99)), float(np.percentile(lateness, 99.9))


def loop_undisturbed(pairs: int, duration_s: float = 8.0) -> None:
    rows = []
    with tempfile.TemporaryDirectory() as tmp, network_namespace() as ns, \
            rig_service(ns, Path(tmp)) as (service, _monitor):
        operator = service.client("operator")
        for pair in range(pairs):
            wait_rig_state(service, ("idle",))
            # the service's run with 5 live clients and 20 pollers at 10 Hz
            job = operator.post("/api/jobs", json={"kind": "run", "duration_s": duration_s}).json()
            stop_load = threading.Event()
            threads = [threading.Thread(target=_live_client, args=(service, job["id"], stop_load)) for _ in range(5)]
            threads += [threading.Thread(target=_poller, args=(service, stop_load)) for _ in range(20)]
            for thread in threads:
                thread.start()
            done = wait_job(operator, job["id"], ENDED, timeout_s=300)
            stop_load.set()
            for thread in threads:
                thread.join()
            ended = time.monotonic()
            served = Path(service.data) / "jobs" / str(job["id"]) / "run.mcap"
            # the same run as a plain `rig run`, beside the idle service, once its bus scan after the job is
            # done (the scan is another master on the bus: a plain run beside it is refused, as it must be)
            _wait_health_after(operator, ended)
            plain_log = Path(tmp) / f"plain-{pair}.mcap"
            plain = run_rig(ns, plain_log, "--duration", str(duration_s))
            if done["state"] != "succeeded" or plain.returncode != 0:
                why = (plain.stderr or "").strip().splitlines()[-1:] or [""]
                print(f"pair {pair}: service {done['state']} ({done.get('reason')}), plain exit {plain.returncode}: {why[0]}")
                continue
            rows.append((_lateness(served), _lateness(plain_log)))
    print(f"\n4. loop lateness: run job under the service (5 live clients, 20 pollers at 10 Hz) / plain rig run, "
          f"{duration_s:g} s runs alternated")
    print(f"{'pair':<6}{'served p99 us':>14}{'plain p99 us':>13}{'ratio':>7}{'served p99.9':>14}{'plain p99.9':>13}{'ratio':>7}")
    ratios99, ratios999 = [], []
    for i, ((s99, s999), (p99, p999)) in enumerate(rows):
        ratios99.append(s99 / p99)
        ratios999.append(s999 / p999)
        print(f"{i:<6}{s99 * 1e6:>14.0f}{p99 * 1e6:>13.0f}{s99 / p99:>7.2f}{s999 * 1e6:>14.0f}{p999 * 1e6:>13.0f}"
              f"{s999 / p999:>7.2f}")
    if rows:
        print(f"median ratio p99 {np.median(ratios99):.2f}, p99.9 {np.median(ratios999):.2f} (goal <= 1.2)")


def _wait_health_after(client: httpx.Client, since: float, timeout_s: float = 120.0) -> None:
    """Until the service is idle with a health check finished after `since` (time.monotonic, one clock
    for every process on the machine)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        rig = client.get("/api/rig").json()
        age = rig["health"]["age_s"]
        if rig["state"] == "idle" and age is not None and time.monotonic() - age > since:
            return
        time.sleep(0.2)
    raise TimeoutError("no health check after the job within 120 s")


def _live_client(service, job_id: int, stop_load: threading.Event) -> None:
    with service.client("viewer", timeout=60) as client, client.stream("GET", f"/api/jobs/{job_id}/live") as stream:
        for _ in stream.iter_lines():
            if stop_load.is_set():
                return


def _poller(service, stop_load: threading.Event) -> None:
    with service.client("viewer") as client:
        while not stop_load.is_set():
            client.get("/api/rig")
            time.sleep(0.1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tries", type=int, default=20)
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--history-jobs", type=int, default=100_000)
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--client-processes", type=int, default=5, help="processes the API clients are spread over")
    parser.add_argument("--only", choices=("estop", "api", "history", "loop", "web"), action="append",
                        help="web: the live view's cost, 10 browser tabs (bench/web.py; not in the default set)")
    args = parser.parse_args()
    only = set(args.only or ("estop", "api", "history", "loop"))
    if "api" in only:
        api_under_load(args.clients, args.seconds, args.client_processes)
    if "history" in only:
        history_page(args.history_jobs)
    if "estop" in only:
        estop_latency(args.tries)
    if "loop" in only:
        loop_undisturbed(args.pairs)
    if "web" in only:
        from bench.web import main as live_view_cost

        live_view_cost(["--tabs", "10", "--pairs", str(args.pairs)])


if __name__ == "__main__":
    main()
