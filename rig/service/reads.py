"""What every page polls, answered from memory while nothing was committed.

Each poll of `/api/rig` or a page of `/api/jobs` cost the service 2-4 ms of CPU, almost all of it
SQLAlchemy building and reading rows that had not changed since the last poll (the framework's own
part was ~20 %). This service is the only writer of its jobs and its rig's state, so the count of its
sessions' commits says when an answer may have changed: an answer read at count n is current while
the count is still n. A commit during the read moves the count, so that answer is never reused.

Tokens are the exception: `rig serve token revoke` writes from another process. The tokens checked and
found live are kept (CheckedTokens), and the ones revoked since dropped every TOKEN_REREAD_S and at once
after the API revoked one; a table older than TOKEN_RECHECK_S is not used (a token revoked elsewhere
after it was used works that much longer at most; one never used is refused at once).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

from sqlalchemy import event
from sqlalchemy.orm import sessionmaker
from starlette.concurrency import run_in_threadpool

from rig.service import auth

T = TypeVar("T")
TOKEN_RECHECK_S = 2.0    # the longest a token revoked by another process is still taken
TOKEN_REREAD_S = 0.5     # how often the checked tokens are read again
log = logging.getLogger(__name__)


class CommitCount:
    """How many commits the given session factories' sessions have made (after each, not before it)."""

    def __init__(self, *factories: sessionmaker) -> None:
        self._lock = threading.Lock()
        self.value = 0
        for factory in factories:
            event.listen(factory, "after_commit", self._bump)

    def _bump(self, _session) -> None:
        with self._lock:     # commits come from the pool's threads and the loop alike
            self.value += 1


class CommitCache(Generic[T]):
    """Answers by key, each valid while the commit count is what it was before the answer was read;
    the least recently used go beyond `size`."""

    def __init__(self, commits: CommitCount, size: int = 256) -> None:
        self.commits, self.size = commits, size
        self._entries: OrderedDict[Hashable, tuple[int, T]] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def stamp(self) -> int:
        """The commit count to keep with an answer about to be read."""
        return self.commits.value

    def get_or_read(self, key: Hashable, read: Callable[[], T]) -> T:
        """The cached answer for key, or read() and keep it (unless a commit came meanwhile: then the next
        get reads again)."""
        cached = self.get(key)
        if cached is not None:
            return cached
        stamp = self.stamp()
        value = read()
        self.put(key, value, stamp)
        return value

    async def get_or_read_in_thread(self, key: Hashable, read: Callable[[], T]) -> T:
        """get_or_read with read() in the thread pool (a read too long for the event loop)."""
        cached = self.get(key)
        if cached is not None:
            return cached
        stamp = self.stamp()
        value = await run_in_threadpool(read)
        self.put(key, value, stamp)
        return value

    def get(self, key: Hashable) -> T | None:
        with self._lock:
            entry = self._entries.get(key)
            if entry is not None and entry[0] == self.commits.value:
                self._entries.move_to_end(key)
                self.hits += 1
                return entry[1]
            self.misses += 1
            return None

    def put(self, key: Hashable, value: T, stamp: int) -> None:
        """Keep value as read after `stamp` (the commit count taken before the read)."""
        if value is None:
            return        # nothing to answer from: asked again next time
        with self._lock:
            self._entries[key] = (stamp, value)
            self._entries.move_to_end(key)
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)


class CheckedTokens:
    """The tokens this service has checked and found live, by hash, in memory. A token's check is on every
    request's path and first on an e-stop's: for a token in the table it is a dict lookup, where a read of
    the store on the event loop took p50 3 ms, p99 21 ms during a run on this machine (the same read
    alone: 0.3 ms).

    A token not in the table is read from the store (and kept when live), so one revoked before it was
    ever used is refused at once. A thread reads the live tokens again every TOKEN_REREAD_S and drops the
    ones revoked since (`rig serve token revoke` writes from another process); the API calls `reread()`
    after it revokes one. A table older than TOKEN_RECHECK_S (its thread stuck behind the database) is not
    used: every check reads the store until it is fresh."""

    def __init__(self, sessions: sessionmaker, clock: Callable[[], float] = time.monotonic,
                 size: int = 1024) -> None:
        self.sessions, self.clock, self.size = sessions, clock, size
        self._snapshot: tuple[float, dict[str, auth.Holder]] = (-math.inf, {})   # one attribute: swapped whole
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    def reread(self) -> None:
        at = self.clock()
        with self.sessions() as session:
            live = auth.live_tokens(session)
        with self._lock:
            _, table = self._snapshot
            self._snapshot = (at, {h: live[h] for h in table if h in live})

    def holder(self, token_hash: str, read: Callable[[], auth.Holder | None]) -> auth.Holder | None:
        """Who holds the token with this hash: from the table while it is fresh, else read() (kept if live)."""
        read_at, table = self._snapshot
        if self.clock() - read_at <= TOKEN_RECHECK_S and token_hash in table:
            return table[token_hash]
        found = read()
        if found is not None:
            with self._lock:
                at, table = self._snapshot
                # kept only if no reread came meanwhile: one after a revocation (the API's) would be undone
                if at == read_at and len(table) < self.size:
                    self._snapshot = (at, {**table, token_hash: found})
        return found

    def start(self, every_s: float = TOKEN_REREAD_S) -> None:
        self.reread()

        def keep_reading() -> None:
            while not self._stopping.wait(every_s):
                try:
                    self.reread()
                except Exception:  # noqa: BLE001 - the table ages out; checks read the store meanwhile
                    log.exception("the checked tokens could not be read again")

        self._thread = threading.Thread(target=keep_reading, name="checked-tokens", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(5)


class PolledReads:
    """The caches of what pages poll, over the service's session factories; `sessions` also reads the
    checked tokens again."""

    def __init__(self, sessions: sessionmaker, *more: sessionmaker) -> None:
        self.commits = CommitCount(sessions, *more)
        self.tokens = CheckedTokens(sessions)
        self.rig: CommitCache = CommitCache(self.commits, size=1)
        self.job_pages: CommitCache[bytes] = CommitCache(self.commits, size=256)
