"""rig.service.reads: a polled answer is reused only while no commit came, never one read across a commit;
a checked token is believed only while the table of them is fresh."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from rig.service import auth
from rig.service.reads import TOKEN_RECHECK_S, CheckedTokens, CommitCache, CommitCount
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


def test_nothing_kept_for_none_and_the_size_bound(sessions) -> None:
    cache: CommitCache[str] = CommitCache(CommitCount(sessions), size=2)
    assert cache.get_or_read("a", lambda: "first") == "first"
    assert cache.get_or_read("a", lambda: "second") == "first"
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


def test_a_checked_token_is_not_read_again_while_the_table_is_fresh(sessions) -> None:
    with sessions() as session:
        token = auth.add_token(session, "op", "operator")
    checked = CheckedTokens(sessions)
    checked.reread()
    read, reads = _checker(sessions, token)
    assert checked.holder(auth.hash_token(token), read) == auth.Holder("op", "operator") and len(reads) == 1
    assert checked.holder(auth.hash_token(token), read) == auth.Holder("op", "operator") and len(reads) == 1
    unknown, reads_unknown = _checker(sessions, "rig_nobody")
    for _ in range(2):
        assert checked.holder(auth.hash_token("rig_nobody"), unknown) is None
    assert len(reads_unknown) == 2          # an unknown token is never kept


def test_a_token_revoked_elsewhere_before_its_first_use_is_refused_at_once(sessions) -> None:
    """As `rig serve token add` then `revoke` from another process, with the table read in between."""
    with sessions() as session:
        token = auth.add_token(session, "temp", "operator")
    checked = CheckedTokens(sessions)
    checked.reread()                       # the thread's read, after the add
    with sessions() as session:
        auth.revoke_token(session, "temp")
    read, _ = _checker(sessions, token)
    assert checked.holder(auth.hash_token(token), read) is None


def test_a_token_revoked_elsewhere_after_use_is_refused_once_the_table_is_read_again_or_too_old(sessions) -> None:
    with sessions() as session:
        token = auth.add_token(session, "gone", "operator")
    clock = _Clock()
    checked = CheckedTokens(sessions, clock=clock)
    checked.reread()
    read, _ = _checker(sessions, token)
    assert checked.holder(auth.hash_token(token), read) is not None       # checked: kept
    with sessions() as session:
        auth.revoke_token(session, "gone")
    assert checked.holder(auth.hash_token(token), read) is not None       # the table is fresh: still taken
    clock.now += TOKEN_RECHECK_S + 0.01                                   # no reread came (its thread stuck)
    assert checked.holder(auth.hash_token(token), read) is None           # the store says revoked
    clock.now -= TOKEN_RECHECK_S + 0.01
    checked.reread()
    assert checked.holder(auth.hash_token(token), read) is None


def test_the_tables_thread_drops_a_revoked_token_and_outlives_a_failed_read(sessions, caplog) -> None:
    with sessions() as session:
        token = auth.add_token(session, "soon-gone", "viewer")
    calls = {"n": 0}

    def flaky():
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError("database locked")
        return sessions()

    checked = CheckedTokens(flaky)
    checked.start(every_s=0.02)
    try:
        assert token_in_table(checked, token, sessions)
        with sessions() as session:
            auth.revoke_token(session, "soon-gone")
        deadline = time.monotonic() + 10
        while token_in_table(checked, token) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not token_in_table(checked, token)
        assert calls["n"] >= 3 and "could not be read again" in caplog.text
    finally:
        checked.stop()


def token_in_table(checked: CheckedTokens, token: str, sessions=None) -> bool:
    """Whether the table answers for the token (with sessions: read it from the store first if not)."""
    def read() -> auth.Holder | None:
        if sessions is None:
            return None
        with sessions() as session:
            return auth.token_for(session, token)

    return checked.holder(auth.hash_token(token), read) is not None


def test_a_check_that_read_the_store_before_a_revocation_does_not_keep_the_token(sessions) -> None:
    """A request's check reads the token live; meanwhile the API revokes it and reads the table again; the
    check's answer stands for its own request only, not for the ones after the revocation."""
    with sessions() as session:
        token = auth.add_token(session, "gone", "operator")
    checked = CheckedTokens(sessions)
    checked.reread()

    def read_then_revoked() -> auth.Holder | None:
        with sessions() as session:
            found = auth.token_for(session, token)
            auth.revoke_token(session, "gone")     # the API's revocation, while this check was under way
        checked.reread()                           # and the API's reread after it
        return found

    assert checked.holder(auth.hash_token(token), read_then_revoked) is not None
    assert not token_in_table(checked, token, sessions)
