"""The HTTP API (FastAPI): `create_app(...)` is the factory `rig serve` runs on uvicorn.

Every route but /api/health needs `Authorization: Bearer TOKEN`; what a role may do is in
rig.service.auth. Every state-changing request is written to the audit table with its answer.
The pages (rig/service/web/, issue #20) are served at / as static files calling this API.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import logging
import re
import time
from contextlib import asynccontextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pydantic_core
from fastapi import Depends, FastAPI, HTTPException, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, Field
from sqlalchemy import select
from sqlalchemy.orm import defer, sessionmaker
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import Headers

from rig.config import ConfigError
from rig.service import auth
from rig.service.jobs import JobRequest, moves_rig, prepare
from rig.service.live import LiveHub
from rig.service.pages_api import add_page_routes
from rig.service.reads import PolledReads
from rig.service.scheduler import ACTIVE, EVENTS_KEPT, FINAL, Scheduler, Settings, StoredFacts, stop_timing
from rig.service.store import Artifact, Audit, Figure, Job, JobEvent, Token, make_engine, open_store, utcnow

WEB = Path(__file__).resolve().parent / "web"
MAX_BODY_BYTES = 1 << 20
PAGE_MAX = 500
KEEPALIVE_S = 15.0
MUTATING = ("POST", "PUT", "PATCH", "DELETE")
log = logging.getLogger("rig.service")


class FastJSON(Response):
    """JSON written by pydantic-core (NaN and infinities as null, as FastAPI's own path writes them) for the
    reads every page polls: an answer that is a Response skips FastAPI's check of a `dict[str, Any]` answer,
    which for a plain function is a second trip through the thread pool (bench/service.py, API under load)."""

    media_type = "application/json"

    def render(self, content: Any) -> bytes:
        return pydantic_core.to_json(content, inf_nan_mode="null")


@dataclass
class Caller:
    name: str
    role: str


class LeaseRequest(BaseModel):
    ttl_s: float = Field(..., gt=0, le=86400, description="seconds the lease lasts unless renewed")


class ConfirmRequest(BaseModel):
    answer: str = Field("yes", pattern="^(yes|no)$", description="yes: the motion may go on; no: cancel it")


class TokenRequest(BaseModel):
    name: str = Field(..., min_length=1, max_length=100)
    role: str = Field(..., pattern="^(viewer|submitter|operator|admin)$")


def create_app(settings: Settings, db_url: str, version: str = "") -> FastAPI:
    """The service's app around its store and scheduler (started and stopped with the app)."""
    _, sessions = open_store(db_url)
    loop_sessions = sessionmaker(make_engine(db_url), expire_on_commit=False)   # the event loop's own reads
    reads = PolledReads(sessions, loop_sessions)
    hub = LiveHub()
    scheduler = Scheduler(settings, sessions, hub)
    with sessions() as session:
        scheduler.stored_facts(session)   # the rig's row exists before the scheduler's thread and the first poll
    if not version:
        from rig.run_log import software_version

        version = software_version()

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        reads.tokens.start()
        scheduler.start()
        try:
            yield
        finally:
            await run_in_threadpool(scheduler.stop)
            reads.tokens.stop()

    app = FastAPI(title="rig serve", version=version, lifespan=lifespan,
                  description="The one owner of a servo-pneumatic HIL rig: jobs, history, live data, leases.")
    app.state.scheduler, app.state.sessions, app.state.hub = scheduler, sessions, hub
    app.add_middleware(_BodyLimit)
    app.add_middleware(_Audit, sessions=sessions)   # outside the body limit: a 413 is audited too
    app.add_middleware(_StopFirst, loop_sessions=loop_sessions, reads=reads, scheduler=scheduler)   # outermost
    _error_handlers(app)
    _routes(app, settings, sessions, loop_sessions, reads, scheduler, hub, version)
    add_page_routes(app, settings, sessions, _caller_dependency(loop_sessions, reads))   # before the mount that would shadow them
    if WEB.is_dir():
        app.mount("/", StaticFiles(directory=WEB, html=True), name="web")
    return app


# ----------------------------------------------------------------------- auth


def _bearer(authorization: str) -> str | None:
    scheme, _, presented = authorization.partition(" ")
    return presented.strip() if scheme.lower() == "bearer" and presented.strip() else None


def _may_cancel(caller: Caller | auth.Holder, owner: str | None) -> bool:
    return owner == caller.name or auth.allows(caller.role, "operator")


def _estop_reason(name: str) -> str:      # the fast path and the route say the same
    return f"e-stop by {name}"


def _cancel_reason(name: str) -> str:
    return f"cancelled by {name}"


def _holder(sessions: sessionmaker, reads: PolledReads, presented: str) -> auth.Holder | None:
    """Who holds the presented token: the checked tokens in memory, else a read of the store."""
    def read() -> auth.Holder | None:
        with sessions() as session:
            return auth.token_for(session, presented)

    return reads.tokens.holder(auth.hash_token(presented), read)


def _authenticate(sessions: sessionmaker, reads: PolledReads, request: Request) -> Caller:
    presented = _bearer(request.headers.get("authorization", ""))
    if presented is None:
        raise HTTPException(401, "a token is needed: Authorization: Bearer TOKEN",
                            headers={"WWW-Authenticate": "Bearer"})

    row = _holder(sessions, reads, presented)
    if row is None:
        raise HTTPException(401, "unknown or revoked token", headers={"WWW-Authenticate": "Bearer"})
    request.state.caller = Caller(row.name, row.role)
    return request.state.caller


def _caller_dependency(loop_sessions: sessionmaker, reads: PolledReads):
    """The token checked on the event loop, against the tokens checked before (rig.service.reads.
    CheckedTokens); one not among them is read on the loop's own connection (no other thread uses it), not
    through a hop to the thread pool before the handler's own."""
    async def caller(request: Request) -> Caller:
        return _authenticate(loop_sessions, reads, request)

    return caller


def _need(caller: Caller, role: str, what: str) -> None:
    if not auth.allows(caller.role, role):
        raise HTTPException(403, f"{what} needs the role {role} or above (this token is {caller.role})")


# ----------------------------------------------------------------- middleware


class _BodyLimit:
    """413 for a body over 1 MiB, declared or streamed (pure ASGI: SSE responses pass untouched)."""

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > MAX_BODY_BYTES:
            await _too_large(send)
            return
        seen = 0

        async def limited():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > MAX_BODY_BYTES:
                    raise _BodyTooLarge
            return message

        try:
            await self.app(scope, limited, send)
        except _BodyTooLarge:
            await _too_large(send)


class _BodyTooLarge(Exception):
    pass


async def _too_large(send) -> None:
    body = json.dumps({"detail": f"request body over {MAX_BODY_BYTES} bytes (1 MiB)"}).encode()
    await send({"type": "http.response.start", "status": 413,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


class _StopFirst:
    """A stop's signal before the rest of the app: for `POST /api/rig/estop` (any valid token) and `POST
    /api/jobs/{id}/cancel` of a running job (its owner or an operator) the token is checked and the child
    signalled here, ahead of routing, validation and the audit row; the route then runs as before (the
    children already signalled are not signalled again) and answers once the valve is safe. FastAPI's way
    from the first look to a handler took p50 4-8 ms, p99 up to 17 ms on a loaded 2-CPU machine.
    Anything unexpected (no token, a bad one, a database error) leaves the request to the route."""

    def __init__(self, app, loop_sessions: sessionmaker, reads: PolledReads, scheduler: Scheduler) -> None:
        self.app, self.sessions, self.reads, self.scheduler = app, loop_sessions, reads, scheduler

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] == "http" and scope["method"] == "POST":
            stop = _STOP_PATHS.fullmatch(scope["path"])
            if stop is not None:
                scope.setdefault("state", {})["arrived_at"] = time.time()   # the service's first look
                try:
                    self._signal(scope, None if stop["rig"] else int(stop["job"]))
                except Exception:  # noqa: BLE001 - the route still runs, answers and audits it
                    log.exception("the stop's fast path failed; the route handles the request")
        await self.app(scope, receive, send)

    def _signal(self, scope, job_id: int | None) -> None:
        presented = _bearer(Headers(scope=scope).get("authorization", ""))
        if presented is None:
            return
        holder = _holder(self.sessions, self.reads, presented)
        if holder is None:
            return
        if job_id is None:
            self.scheduler.estop_all(_estop_reason(holder.name))
            return
        child = self.scheduler.child_of(job_id)
        if child is not None and _may_cancel(holder, child.owner):
            self.scheduler.stop_job(child, _cancel_reason(holder.name))


_STOP_PATHS = re.compile(r"/api/(?P<rig>rig/estop)|/api/jobs/(?P<job>[0-9]{1,18})/cancel")


class _Audit:
    """One audit row per state-changing request, written before its answer goes out (a client reading the
    audit next finds it), except for a stop (`request.state.audit_after_answer`): the valve first, then the
    answer, then the row. A request that failed inside is audited as 500. Pure ASGI: no task per request."""

    def __init__(self, app, sessions: sessionmaker) -> None:
        self.app, self.sessions = app, sessions

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http" or scope["method"] not in MUTATING:
            await self.app(scope, receive, send)
            return
        scope.setdefault("state", {}).setdefault("arrived_at", time.time())   # a stop's timing: its first look
        status, written = 500, False

        async def write() -> None:
            nonlocal written
            written = True
            await run_in_threadpool(self._write, scope, status)

        async def sending(message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            elif message["type"] == "http.response.body" and not message.get("more_body") and not written:
                if (scope.get("state") or {}).get("audit_after_answer"):
                    await send(message)
                    await write()
                    return
                await write()
            await send(message)

        try:
            await self.app(scope, receive, sending)
        finally:
            if not written:
                await write()

    def _write(self, scope, status: int) -> None:
        state = scope.get("state") or {}
        caller = state.get("caller")
        with self.sessions() as session:
            session.add(Audit(who=caller.name if caller else "-", role=caller.role if caller else "-",
                              method=scope["method"], path=str(scope.get("path", ""))[:500], status=status,
                              detail=str(state.get("audit_detail", ""))[:2000]))
            session.commit()


def _error_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = list(exc.errors())
        request.state.audit_detail = _one_line(errors)
        return JSONResponse({"detail": request.state.audit_detail, "errors": json.loads(json.dumps(
            [{k: e.get(k) for k in ("loc", "msg", "type")} for e in errors], default=str))}, status_code=422)

    @app.exception_handler(ConfigError)
    async def refused(request: Request, exc: ConfigError) -> JSONResponse:
        request.state.audit_detail = str(exc)
        return JSONResponse({"detail": str(exc)}, status_code=422)


def _one_line(errors: list[dict[str, Any]]) -> str:
    """The first error as `key: why`, the way the commands say it (body.kind -> kind)."""
    if not errors:
        return "invalid request"
    error = errors[0]
    loc = [str(p) for p in error.get("loc", ()) if p != "body"]
    kinds = "run, test, commission, simulate"
    if error.get("type") == "json_invalid":
        return f"body: not valid JSON ({error.get('ctx', {}).get('error', error.get('msg'))})"
    if error.get("type") == "union_tag_not_found":
        return f"kind: missing (one of {kinds})"
    if error.get("type") == "union_tag_invalid":
        return f"kind: {error.get('ctx', {}).get('tag')!r} is not a job kind (one of {kinds})"
    if loc and loc[0] in ("run", "test", "commission", "simulate"):
        loc = loc[1:]   # the union's member name, not a key
    key = ".".join(loc) or "body"
    message = "missing" if error.get("type") == "missing" else error.get("msg", "invalid")
    return f"{key}: {message}"


# ---------------------------------------------------------------------- routes


def _routes(app: FastAPI, settings: Settings, sessions: sessionmaker, loop_sessions: sessionmaker,
            reads: PolledReads, scheduler: Scheduler, hub: LiveHub, version: str) -> None:
    Authed = Depends(_caller_dependency(loop_sessions, reads))

    def rig_state() -> dict[str, Any]:
        """On the event loop: the stored facts (two small indexed reads, or none since the last commit)
        and what the scheduler holds. What every page polls answers without a thread-pool hop."""
        def stored() -> StoredFacts:
            with loop_sessions() as session:
                return scheduler.stored_facts(session)

        return scheduler.rig_state_from(reads.rig.get_or_read("rig", stored))

    @app.get("/api/health", tags=["rig"])
    async def health() -> dict[str, Any]:
        """No token needed (a load balancer, systemd): the service answers and what the rig is doing."""
        return {"ok": True, "version": version, "rig": rig_state()["state"]}

    @app.get("/api/rig", tags=["rig"])
    async def rig(caller: Caller = Authed) -> FastJSON:
        return FastJSON(rig_state())

    @app.post("/api/rig/clear", tags=["rig"])
    def clear(request: Request, caller: Caller = Authed) -> dict[str, Any]:
        _need(caller, "operator", "clearing a fault")
        was = scheduler.clear_fault()
        request.state.audit_detail = f"cleared: {was}" if was else "no fault latched"
        return {"cleared": was}

    @app.post("/api/rig/estop", tags=["rig"])
    async def estop(request: Request, caller: Caller = Authed) -> dict[str, Any]:
        """Whatever runs, at once; answered after the safe command is on the bus. Latches a fault.
        `timing`: when the request reached the handler, each job's signal and its word that the valve is safe."""
        started, received_at = time.perf_counter(), time.time()
        reason = _estop_reason(caller.name)
        children = scheduler.estop_all(reason)            # the signals first: nothing before them but the token
        latched = asyncio.ensure_future(run_in_threadpool(scheduler.latch_fault, reason))   # while valves go safe
        safe = await scheduler.until_safe(children)
        await latched                                     # a client reading the rig next sees the fault
        answer = {"stopped": [c.job_id for c in children], "safe": safe,
                  "timing": [stop_timing(c) for c in children],
                  "answered_after_s": time.perf_counter() - started, "received_at": received_at,
                  "arrived_at": getattr(request.state, "arrived_at", received_at)}
        request.state.audit_detail = json.dumps(answer)
        request.state.audit_after_answer = True
        return answer

    @app.post("/api/rig/lease", tags=["leases"])
    def take_lease(request: Request, body: LeaseRequest, caller: Caller = Authed) -> JSONResponse:
        _need(caller, "operator", "a lease")
        ok, lease = scheduler.take_lease(caller.name, body.ttl_s)
        request.state.audit_detail = json.dumps(lease)
        if not ok:
            return JSONResponse({"detail": f"the rig is leased by {lease['holder']} until {lease['expires_at']}",
                                 "lease": lease}, status_code=409)
        return JSONResponse(lease, status_code=201)

    @app.post("/api/rig/lease/renew", tags=["leases"])
    def renew_lease(body: LeaseRequest, caller: Caller = Authed) -> dict[str, Any]:
        _need(caller, "operator", "a lease")
        ok, lease = scheduler.renew_lease(caller.name, body.ttl_s)
        if not ok:
            raise HTTPException(409, "this token holds no lease (it expired, or another holds the rig)")
        return lease or {}

    @app.delete("/api/rig/lease", tags=["leases"])
    def end_lease(caller: Caller = Authed) -> dict[str, Any]:
        _need(caller, "operator", "a lease")
        if not scheduler.end_lease(None if caller.role == "admin" else caller.name):
            raise HTTPException(409, "this token holds no lease")
        return {"released": True}

    @app.post("/api/jobs", status_code=201, tags=["jobs"])
    async def submit(request: Request, body: JobRequest, caller: Caller = Authed) -> dict[str, Any]:
        """Validated completely (as the command would) before anything is queued."""
        _need(caller, "operator" if moves_rig(body) else "submitter", f"a {body.kind} job like this")
        prepared = await run_in_threadpool(prepare, body, settings.config_path, settings.workdir)
        stored = dict(prepared.request)
        if prepared.plan_text is not None:
            stored.update(_plan_text=prepared.plan_text, _cases=prepared.cases, _overrides=prepared.overrides)

        def insert() -> dict[str, Any]:
            with sessions() as session:
                job = Job(kind=prepared.kind, state="queued", priority=body.priority, moves_rig=prepared.moves_rig,
                          owner=caller.name, request=stored, config_name=prepared.config_name,
                          config_yaml=prepared.config_yaml, controller=prepared.controller, version=version,
                          queue_timeout_s=body.queue_timeout_s,
                          max_duration_s=prepared.max_duration_s)
                session.add(job)
                session.commit()
                return _job_json(session, job, full=False)

        answer = await run_in_threadpool(insert)
        request.state.audit_detail = f"job {answer['id']} ({answer['kind']}) queued"
        scheduler.wake()
        return answer

    @app.get("/api/jobs", tags=["jobs"])
    async def jobs(caller: Caller = Authed, kind: str | None = None, state: str | None = None,
             since: dt.datetime | None = None, until: dt.datetime | None = None, config: str | None = None,
             controller: str | None = None, owner: str | None = None,
             order: str = Query("newest", pattern="^(newest|oldest)$"),
             limit: int = Query(50, ge=1, le=PAGE_MAX), cursor: int | None = Query(None, ge=1)) -> Response:
        """Newest first (order=oldest: in submission order); `next_cursor` pages on. `controller` is the
        job list's (`eq16`, `eq16 + observer`); `state`: comma-separated."""
        key = (kind, state, since, until, config, controller, owner, order, limit, cursor)
        return Response(await reads.job_pages.get_or_read_in_thread(key, lambda: job_page(*key)),
                        media_type="application/json")

    def job_page(kind: str | None, state: str | None, since: dt.datetime | None, until: dt.datetime | None,
                 config: str | None, controller: str | None, owner: str | None, order: str, limit: int,
                 cursor: int | None) -> bytes:
        newest = order == "newest"
        query = (select(Job).options(defer(Job.config_yaml))   # a page of the list: the job's own page has it
                 .order_by(Job.id.desc() if newest else Job.id).limit(limit + 1))
        if kind:
            query = query.where(Job.kind == kind)
        if state:
            query = query.where(Job.state.in_(state.split(",")))
        if since:
            query = query.where(Job.submitted_at >= _naive(since))
        if until:
            query = query.where(Job.submitted_at < _naive(until))
        if config:
            query = query.where(Job.config_name == config)
        if controller:
            query = query.where(Job.controller == controller)
        if owner:
            query = query.where(Job.owner == owner)
        if cursor:
            query = query.where(Job.id < cursor if newest else Job.id > cursor)
        with sessions() as session:
            rows = session.scalars(query).all()
            positions = _queue_positions(session) if any(job.state == "queued" for job in rows) else {}
            page = [_job_json(session, job, full=False, artifacts=False, positions=positions) for job in rows[:limit]]
        return pydantic_core.to_json({"jobs": page, "next_cursor": rows[limit - 1].id if len(rows) > limit else None},
                                     inf_nan_mode="null")

    @app.get("/api/jobs/{job_id}", tags=["jobs"])
    def job(job_id: int, caller: Caller = Authed) -> FastJSON:
        with sessions() as session:
            return FastJSON(_job_json(session, _job(session, job_id), full=True))

    @app.get("/api/jobs/{job_id}/events", tags=["jobs"])
    def job_events(job_id: int, caller: Caller = Authed, level: str | None = None,
                   limit: int = Query(500, ge=1, le=EVENTS_KEPT + 1),
                   after: int | None = Query(None, ge=0)) -> FastJSON:
        """What the job's loop and the service said, in order (trips, states, warnings, stop, safe, end);
        `after` (an event id) pages on. `level`: comma-separated (info, warning, error)."""
        query = select(JobEvent).where(JobEvent.job_id == job_id).order_by(JobEvent.id).limit(limit)
        if level:
            query = query.where(JobEvent.level.in_(level.split(",")))
        if after is not None:
            query = query.where(JobEvent.id > after)
        with sessions() as session:
            _job(session, job_id)
            rows = session.scalars(query).all()
        return FastJSON({"events": [{"id": r.id, "at": _iso(r.at), "t_s": r.t_s, "level": r.level, "kind": r.kind,
                                     "message": r.message} for r in rows],
                         "next_after": rows[-1].id if len(rows) == limit else None})

    @app.get("/api/jobs/{job_id}/artifacts/{name:path}", tags=["jobs"])
    def artifact(job_id: int, name: str, caller: Caller = Authed) -> FileResponse:
        """One of the job's own files, by the name its record lists (nothing else under DATA, nothing outside)."""
        with sessions() as session:
            _job(session, job_id)
            row = session.scalar(select(Artifact).where(Artifact.job_id == job_id, Artifact.name == name))
        if row is None:
            raise HTTPException(404, f"job {job_id} has no artifact {name!r}")
        path = (settings.data_dir / row.path).resolve()
        if not path.is_relative_to(settings.data_dir.resolve()) or not path.is_file():
            raise HTTPException(404, f"job {job_id} has no artifact {name!r}")
        return FileResponse(path, filename=Path(row.name).name)

    async def _child_or_end(job_id: int, timeout_s: float = 5.0) -> tuple[Any, str]:
        """The job's child, or None with its final state; a job between the two (the scheduler starting
        or finishing it this moment) is looked at again until it is one or the other."""
        deadline = time.monotonic() + timeout_s
        while True:
            child = scheduler.child_of(job_id)
            with loop_sessions() as session:
                state = _job(session, job_id).state
            if child is not None or state in FINAL or time.monotonic() > deadline:
                return child, state
            await asyncio.sleep(0.01)

    @app.post("/api/jobs/{job_id}/cancel", tags=["jobs"])
    async def cancel(job_id: int, request: Request, caller: Caller = Authed) -> dict[str, Any]:
        """Queued: removed. Running: the e-stop path, answered after the safe command is on the bus."""
        received_at = time.time()
        with loop_sessions() as session:
            row = _job(session, job_id)
            owner, state = row.owner, row.state
        if not _may_cancel(caller, owner):
            _need(caller, "operator", "cancelling another's job")
        if state == "queued" and await run_in_threadpool(_dequeue, sessions, job_id, caller.name):
            request.state.audit_detail = f"job {job_id} removed from the queue"
            return {"id": job_id, "state": "cancelled", "safe": True}
        child, state = await _child_or_end(job_id)
        if child is None:
            raise HTTPException(409, f"job {job_id} has ended already ({state})")
        started = time.perf_counter()
        scheduler.stop_job(child, _cancel_reason(caller.name))
        answer = {"id": job_id, "state": "cancelling", "safe": await scheduler.until_safe([child]),
                  "answered_after_s": time.perf_counter() - started,
                  "received_at": received_at, "arrived_at": getattr(request.state, "arrived_at", received_at),
                  "timing": [stop_timing(child)]}
        request.state.audit_detail = json.dumps(answer)
        request.state.audit_after_answer = True
        return answer

    @app.post("/api/jobs/{job_id}/confirm", tags=["jobs"])
    def confirm(job_id: int, request: Request, body: ConfirmRequest | None = None,
                caller: Caller = Authed) -> dict[str, Any]:
        _need(caller, "operator", "confirming a motion")
        answer = (body or ConfirmRequest()).answer
        with sessions() as session:
            row = _job(session, job_id)
            question = row.question
        if row.state != "awaiting_confirmation" or not scheduler.answer(job_id, answer == "yes"):
            raise HTTPException(409, f"job {job_id} is not awaiting a confirmation ({row.state})")
        request.state.audit_detail = f"{answer}: {question}"
        return {"id": job_id, "answer": answer, "question": question}

    @app.get("/api/jobs/{job_id}/live", tags=["jobs"])
    async def live(job_id: int, request: Request, caller: Caller = Authed) -> StreamingResponse:
        """Server-sent events: `state`, `event`, `cycles` (<= 50 Hz samples); a late joiner first gets the
        current state and the last second of cycles. Ends after the job's final state."""
        row = await run_in_threadpool(_job_row, sessions, job_id)
        queue, first = hub.subscribe(job_id, asyncio.get_running_loop())
        if not first or row.state in FINAL:
            first = [{"type": "state", "state": row.state, "job": job_id, "final": row.state in FINAL,
                      "question": row.question}] + [m for m in first if m["type"] == "cycles"]

        async def stream():
            try:
                for message in first:
                    yield _sse(message)
                if row.state in FINAL:
                    return
                while True:
                    try:
                        message = await asyncio.wait_for(queue.get(), KEEPALIVE_S)
                    except TimeoutError:
                        yield ": keep-alive\n\n"
                        continue
                    yield _sse(message)
                    if message["type"] == "state" and message.get("final"):
                        return
            finally:
                hub.unsubscribe(job_id, queue)

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})

    @app.get("/api/figures", tags=["history"])
    def figures(key: str, caller: Caller = Authed, kind: str | None = None, case: str | None = None,
                config: str | None = None, controller: str | None = None,
                limit: int = Query(100, ge=1, le=10_000)) -> FastJSON:
        """One figure across jobs, oldest first (the newest `limit` of them); `config` and `controller`
        keep the jobs that ran that config file or that law (a trend compares like with like)."""
        query = (select(Figure, Job.config_name, Job.controller).join(Job, Job.id == Figure.job_id)
                 .where(Figure.key == key).order_by(Figure.at.desc(), Figure.id.desc()).limit(limit))
        if kind:
            query = query.where(Figure.kind == kind)
        if case is not None:
            query = query.where(Figure.case == case)
        if config:
            query = query.where(Job.config_name == config)
        if controller:
            query = query.where(Job.controller == controller)
        with sessions() as session:
            rows = list(reversed(session.execute(query).all()))
        return FastJSON({"key": key, "points": [{"job": r.job_id, "kind": r.kind, "case": r.case, "value": r.value,
                                                 "at": _iso(r.at), "config": config_name, "controller": law}
                                                for r, config_name, law in rows]})

    @app.get("/api/tokens", tags=["admin"])
    def tokens(caller: Caller = Authed) -> dict[str, Any]:
        _need(caller, "admin", "managing tokens")
        with sessions() as session:
            return {"tokens": [_token_json(t) for t in auth.list_tokens(session)]}

    @app.post("/api/tokens", status_code=201, tags=["admin"])
    def add_token(request: Request, body: TokenRequest, caller: Caller = Authed) -> dict[str, Any]:
        _need(caller, "admin", "managing tokens")
        with sessions() as session:
            try:
                token = auth.add_token(session, body.name, body.role)
            except auth.TokenError as exc:
                raise HTTPException(409, str(exc)) from None
        reads.tokens.reread()
        request.state.audit_detail = f"token {body.name} ({body.role}) added"
        return {"name": body.name, "role": body.role, "token": token}

    @app.delete("/api/tokens/{name}", tags=["admin"])
    def revoke_token(name: str, request: Request, caller: Caller = Authed) -> dict[str, Any]:
        _need(caller, "admin", "managing tokens")
        with sessions() as session:
            try:
                auth.revoke_token(session, name)
            except auth.TokenError as exc:
                raise HTTPException(404, str(exc)) from None
        reads.tokens.reread()     # refused from the next request on
        request.state.audit_detail = f"token {name} revoked"
        return {"revoked": name}

    @app.get("/api/audit", tags=["admin"])
    def audit(caller: Caller = Authed, limit: int = Query(100, ge=1, le=PAGE_MAX),
              cursor: int | None = Query(None, ge=1)) -> dict[str, Any]:
        _need(caller, "admin", "the audit")
        query = select(Audit).order_by(Audit.id.desc()).limit(limit + 1)
        if cursor:
            query = query.where(Audit.id < cursor)
        with sessions() as session:
            rows = session.scalars(query).all()
        return {"audit": [{"id": r.id, "at": _iso(r.at), "who": r.who, "role": r.role, "method": r.method,
                           "path": r.path, "status": r.status, "detail": r.detail} for r in rows[:limit]],
                "next_cursor": rows[limit - 1].id if len(rows) > limit else None}


def _job_row(sessions: sessionmaker, job_id: int) -> Job:
    with sessions() as session:
        return _job(session, job_id)


def _dequeue(sessions: sessionmaker, job_id: int, who: str) -> bool:
    """A queued job removed; False when it was no longer queued (the scheduler had just started it)."""
    with sessions() as session:
        row = session.get(Job, job_id)
        if row is None or row.state != "queued":
            return False
        row.state, row.ended_at, row.reason = "cancelled", utcnow(), f"cancelled by {who} (queued)"
        session.commit()
        return True


def _job(session, job_id: int) -> Job:
    row = session.get(Job, job_id)
    if row is None:
        raise HTTPException(404, f"no job {job_id}")
    return row


def _queue_positions(session) -> dict[int, int]:
    """Every queued job's place in the queue (1 = next), in the scheduler's order, in one query."""
    queued = session.scalars(select(Job.id).where(Job.state == "queued")
                             .order_by(Job.priority.desc(), Job.submitted_at, Job.id)).all()
    return {job_id: place for place, job_id in enumerate(queued, start=1)}


def _job_json(session, job: Job, full: bool, artifacts: bool = True,
              positions: dict[int, int] | None = None) -> dict[str, Any]:
    """positions: the queue's places (`_queue_positions`), when a page of jobs is answered at once."""
    request = {k: v for k, v in (job.request or {}).items() if not k.startswith("_")}
    answer: dict[str, Any] = {
        "id": job.id, "kind": job.kind, "state": job.state, "priority": job.priority, "moves_rig": job.moves_rig,
        "owner": job.owner, "submitted_at": _iso(job.submitted_at), "started_at": _iso(job.started_at),
        "ended_at": _iso(job.ended_at), "request": request, "overrides": request.get("set", []),
        "config": job.config_name, "controller": job.controller, "version": job.version, "summary": job.summary,
        "verdicts": job.verdicts,
        "trip": job.trip, "reason": job.reason, "question": job.question, "exit_code": job.exit_code,
        "queue_timeout_s": job.queue_timeout_s, "max_duration_s": job.max_duration_s,
    }
    if full:
        answer["config_yaml"] = job.config_yaml
        if job.request and job.request.get("_plan_text"):
            answer["plan_yaml"] = job.request["_plan_text"]
    if job.state == "queued":
        answer["queue_position"] = (positions if positions is not None else _queue_positions(session)).get(job.id)
    if artifacts:
        rows = session.scalars(select(Artifact).where(Artifact.job_id == job.id).order_by(Artifact.name)).all()
        answer["artifacts"] = [{"name": a.name, "size": a.size, "sha256": a.sha256,
                                "url": f"/api/jobs/{job.id}/artifacts/{a.name}"} for a in rows]
    return answer


def _token_json(token: Token) -> dict[str, Any]:
    return {"name": token.name, "role": token.role, "created_at": _iso(token.created_at),
            "revoked_at": _iso(token.revoked_at)}


def _sse(message: dict[str, Any]) -> str:
    return f"event: {message['type']}\ndata: {json.dumps(message, default=str)}\n\n"


def _iso(value: dt.datetime | None) -> str | None:
    return None if value is None else value.replace(tzinfo=dt.UTC).isoformat()


def _naive(value: dt.datetime) -> dt.datetime:
    return value.astimezone(dt.UTC).replace(tzinfo=None) if value.tzinfo else value


__all__ = ["create_app", "ACTIVE"]
