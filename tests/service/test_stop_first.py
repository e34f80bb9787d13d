"""The stops' fast path (rig.service.app._StopFirst): the child is signalled before the app behind it runs,
only for a token that may stop it; anything else is left to the route. A recorded scheduler, a real store."""

from __future__ import annotations

import asyncio
import datetime as dt
from pathlib import Path
from types import SimpleNamespace

import pytest

from rig.service import auth
from rig.service.app import _StopFirst
from rig.service.reads import CheckedTokens
from rig.service.store import Job, open_store


class RecordedScheduler:
    def __init__(self) -> None:
        self.child = SimpleNamespace(job_id=7, owner="sam")
        self.stops: list[tuple[str, object]] = []

    def estop_all(self, reason: str) -> list:
        self.stops.append(("estop", reason))
        return [self.child]

    def child_of(self, job_id: int):
        return self.child if job_id == self.child.job_id else None

    def stop_job(self, child, reason: str) -> None:
        self.stops.append(("cancel", reason))


@pytest.fixture
def store(tmp_path: Path):
    _, sessions = open_store(f"sqlite:///{tmp_path / 'rig.db'}")
    with sessions() as session:
        tokens = {name: auth.add_token(session, name, role)
                  for name, role in (("vic", "viewer"), ("sam", "submitter"), ("olga", "operator"))}
        session.add(Job(id=7, kind="run", state="running", priority=0, moves_rig=True, owner="sam",
                        submitted_at=dt.datetime(2026, 12, 21), request={"kind": "run"}, config_name="c.yaml",
                        config_yaml="", version="t"))
        session.commit()
    return sessions, tokens


def _holder(sessions, token: str | None) -> auth.Holder | None:
    with sessions() as session:
        return auth.token_for(session, token or "")


def call(sessions, scheduler, path: str, token: str | None, method: str = "POST", table: bool = False) -> list:
    """The stops the scheduler had been asked for when the app behind the middleware was reached (table:
    the token checked once before, as a running service has it after a page polled; else the store is read)."""
    seen: list = []

    async def inner(scope, receive, send) -> None:
        seen.extend(scheduler.stops)

    headers = [(b"authorization", f"Bearer {token}".encode())] if token else []
    scope = {"type": "http", "method": method, "path": path, "headers": headers}
    tokens = CheckedTokens(sessions)
    if table:      # the token checked once already (a page polled with it), as a running service has it
        tokens.reread()
        tokens.holder(auth.hash_token(token or ""), lambda: _holder(sessions, token))
    asyncio.run(_StopFirst(inner, sessions, SimpleNamespace(tokens=tokens), scheduler)(scope, None, None))
    return seen


@pytest.mark.parametrize(("path", "who", "stopped"), [
    ("/api/rig/estop", "vic", [("estop", "e-stop by vic")]),              # any token may e-stop
    ("/api/jobs/7/cancel", "sam", [("cancel", "cancelled by sam")]),      # its owner
    ("/api/jobs/7/cancel", "olga", [("cancel", "cancelled by olga")]),    # an operator
    ("/api/jobs/7/cancel", "vic", []),                                    # neither: the route answers 403
    ("/api/jobs/8/cancel", "olga", []),                                   # not running: the route decides
    ("/api/jobs/7/confirm", "olga", []),                                  # not a stop
])
@pytest.mark.parametrize("table", [True, False], ids=["tokens-in-memory", "tokens-read"])
def test_the_signal_goes_before_the_app_only_for_who_may_stop(store, path, who, stopped, table) -> None:
    sessions, tokens = store
    assert call(sessions, RecordedScheduler(), path, tokens[who], table=table) == stopped


@pytest.mark.parametrize("table", [True, False], ids=["tokens-in-memory", "tokens-read"])
@pytest.mark.parametrize("token", [None, "rig_not-a-token"])
def test_no_token_or_a_wrong_one_stops_nothing_here(store, token, table) -> None:
    sessions, _ = store
    assert call(sessions, RecordedScheduler(), "/api/rig/estop", token, table=table) == []


def test_a_token_revoked_since_the_table_was_read_still_e_stops_until_it_is_read_again(store) -> None:
    """Within TOKEN_RECHECK_S a revoked token is taken from the table (for a stop, the safe side); the
    next read of the table refuses it."""
    sessions, tokens = store
    live = CheckedTokens(sessions)
    live.reread()
    live.holder(auth.hash_token(tokens["vic"]), lambda: _holder(sessions, tokens["vic"]))   # vic's page polled
    with sessions() as session:
        auth.revoke_token(session, "vic")
    scheduler = RecordedScheduler()

    def estop() -> list:
        scope = {"type": "http", "method": "POST", "path": "/api/rig/estop",
                 "headers": [(b"authorization", f"Bearer {tokens['vic']}".encode())]}

        async def inner(scope, receive, send) -> None:
            pass

        asyncio.run(_StopFirst(inner, sessions, SimpleNamespace(tokens=live), scheduler)(scope, None, None))
        return list(scheduler.stops)

    assert estop() == [("estop", "e-stop by vic")]
    scheduler.stops.clear()
    live.reread()
    assert estop() == []


def test_a_get_of_a_stop_path_is_not_a_stop(store) -> None:
    sessions, tokens = store
    assert call(sessions, RecordedScheduler(), "/api/rig/estop", tokens["olga"], method="GET") == []


def test_a_failing_store_leaves_the_request_to_the_route(store) -> None:
    _, tokens = store

    def broken():
        raise OSError("disk gone")

    assert call(broken, RecordedScheduler(), "/api/rig/estop", tokens["olga"]) == []
