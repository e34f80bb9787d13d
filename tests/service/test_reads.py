"""rig.service.reads: a polled answer is reused only while no commit came, never one read across a commit;
the table of live tokens is believed only while it is fresh."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from rig.service import auth
from rig.service.reads import TOKEN_RECHECK_S, CommitCache, CommitCount, LiveTokens
from rig.service.store import Job, open_store


@pytest.fixture
def sessions(tmp_path: Path):
    _, factory = open_store(f"sqlite:///{tmp_path / 'rig.db'}")
    return factory


def _queued(sessions) -> int:
    with sessions() as session:
        return session.query(Job).filter(Job.state == "queued").count()


def _add_job(sessions, job_id: int) -> None:
    import datetime as dt

    with sessions() as session:
        session.add(Job(id=job_id, kind="run", state="queued", priority=0, moves_rig=True, owner="t",
                        submitted_at=dt.datetime(2026, 12, 21), request={"kind": "run"}, config_name="c.yaml",
                        config_yaml="", version="t"))
        session.commit()


def test_an_answer_is_reused_until_a_commit_then_read_again(sessions) -> None:
    cache: CommitCache[int] = CommitCache(CommitCount(sessions))
    reads = []

    def read() -> int:
        reads.append(1)
        return _queued(sessions)

    assert cache.get_or_read("q", read) == 0 and cache.get_or_read("q", read) == 0
    assert len(reads) == 1
    _add_job(sessions, 1)
    assert cache.get_or_read("q", read) == 1 and len(reads) == 2


def test_a_commit_during_the_read_is_never_hidden(sessions) -> None:
    """The read saw the old rows, a commit landed before it returned: that answer is not reused."""
    cache: CommitCache[int] = CommitCache(CommitCount(sessions))

    def read_then_commit() -> int:
        seen = _queued(sessions)
        _add_job(sessions, 1)          # another request's write, while this one was reading
        return seen

    assert cache.get_or_read("q", read_then_commit) == 0
    assert cache.get_or_read("q", lambda: _queued(sessions)) == 1


def test_commits_of_either_factory_count(tmp_path: Path) -> None:
    _, pool = open_store(f"sqlite:///{tmp_path / 'rig.db'}")
    _, loop = open_store(f"sqlite:///{tmp_path / 'rig.db'}")
    commits = CommitCount(pool, loop)
    _add_job(pool, 1)
    _add_job(loop, 2)
    assert commits.value == 2
    with pool() as session:            # a read alone commits nothing
        session.get(Job, 1)
    assert commits.value == 2


def test_max_age_and_nothing_kept_for_none_and_the_size_bound(sessions) -> None:
    now = [0.0]
    cache: CommitCache[str] = CommitCache(CommitCount(sessions), size=2, max_age_s=2.0, clock=lambda: now[0])
    assert cache.get_or_read("a", lambda: "first") == "first"
    now[0] = 1.9
    assert cache.get_or_read("a", lambda: "second") == "first"
    now[0] = 2.1
    assert cache.get_or_read("a", lambda: "third") == "third"          # older than max_age_s: asked again
    assert cache.get_or_read("unknown", lambda: None) is None
    assert cache.get_or_read("unknown", lambda: "now known") == "now known"   # a None was not kept
    cache.get_or_read("b", lambda: "b")
    cache.get_or_read("c", lambda: "c")
    assert cache.get("a") is None                                     # the least recently used went


class _Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _checker(sessions, token: str):
    reads: list[str] = []

    def read() -> auth.Holder | None:
        reads.append(token)
        with sessions() as session:
            return auth.token_for(session, token)

    return read, reads


def test_a_token_in_a_fresh_table_is_not_read_and_one_added_since_is(sessions) -> None:
    with sessions() as session:
        old = auth.add_token(session, "old", "viewer")
    live = LiveTokens(sessions)
    live.reread()
    with sessions() as session:
        new = auth.add_token(session, "new", "operator")    # as `rig serve token add` does, from another process
    read_old, reads_old = _checker(sessions, old)
    read_new, reads_new = _checker(sessions, new)
    assert live.holder(auth.hash_token(old), read_old) == auth.Holder("old", "viewer") and reads_old == []
    assert live.holder(auth.hash_token(new), read_new) == auth.Holder("new", "operator") and len(reads_new) == 1
    unknown, reads_unknown = _checker(sessions, "rig_nobody")
    assert live.holder(auth.hash_token("rig_nobody"), unknown) is None and len(reads_unknown) == 1


def test_a_token_revoked_elsewhere_is_refused_once_the_table_is_read_again_or_too_old(sessions) -> None:
    with sessions() as session:
        token = auth.add_token(session, "gone", "operator")
    clock = _Clock()
    live = LiveTokens(sessions, clock=clock)
    live.reread()
    with sessions() as session:
        auth.revoke_token(session, "gone")
    read, _ = _checker(sessions, token)
    assert live.holder(auth.hash_token(token), read) is not None           # the table is fresh: still taken
    clock.now += TOKEN_RECHECK_S + 0.01                                     # no reread came (its thread stuck)
    assert live.holder(auth.hash_token(token), read) is None                # the store says revoked
    clock.now -= TOKEN_RECHECK_S + 0.01
    live.reread()
    assert live.holder(auth.hash_token(token), read) is None


def test_the_tables_thread_reads_it_again_and_outlives_a_failed_read(sessions, caplog) -> None:
    with sessions() as session:
        token = auth.add_token(session, "soon-gone", "viewer")
    calls = {"n": 0}

    def flaky():
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError("database locked")
        return sessions()

    live = LiveTokens(flaky)
    live.start(every_s=0.02)
    try:
        with sessions() as session:
            auth.revoke_token(session, "soon-gone")
        deadline = time.monotonic() + 10
        while token_in_table(live, token) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not token_in_table(live, token)
        assert calls["n"] >= 3 and "could not be read again" in caplog.text
    finally:
        live.stop()


def token_in_table(live: LiveTokens, token: str) -> bool:
    return live.holder(auth.hash_token(token), lambda: None) is not None


def test_a_read_begun_before_a_later_one_does_not_bring_a_revoked_token_back(sessions, monkeypatch) -> None:
    """The table's thread begins a read, the API revokes a token and reads the table again, then the
    thread's older read ends: the API's table stays."""
    with sessions() as session:
        token = auth.add_token(session, "gone", "operator")
        before = auth.live_tokens(session)          # what the thread's read, begun at 100.0, brings
    clock = _Clock()
    live = LiveTokens(sessions, clock=clock)
    with sessions() as session:
        auth.revoke_token(session, "gone")
    clock.now = 100.1
    live.reread()                                    # the API's, after its commit
    assert not token_in_table(live, token)
    clock.now = 100.0
    monkeypatch.setattr("rig.service.reads.auth.live_tokens", lambda _session: before)
    live.reread()                                    # the thread's, stamped when it began
    clock.now = 100.2
    assert not token_in_table(live, token)
