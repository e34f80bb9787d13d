"""rig.service.reads: a polled answer is reused only while no commit came, never one read across a commit."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig.service.reads import CommitCache, CommitCount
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
