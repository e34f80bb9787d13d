"""What every page polls, answered from memory while nothing was committed.

Each poll of `/api/rig` or a page of `/api/jobs` cost the service 2-4 ms of CPU, almost all of it
SQLAlchemy building and reading rows that had not changed since the last poll (the framework's own
part was ~20 %). This service is the only writer of its jobs and its rig's state, so the count of its
sessions' commits says when an answer may have changed: an answer read at count n is current while
the count is still n. A commit during the read moves the count, so that answer is never reused.

Tokens are the exception: `rig serve token revoke` writes from another process. A token's check is
reused for TOKEN_RECHECK_S at most (a revoked token works that much longer), and after any commit here
(a revocation through the API takes at once).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

from sqlalchemy import event
from sqlalchemy.orm import sessionmaker
from starlette.concurrency import run_in_threadpool

T = TypeVar("T")
TOKEN_RECHECK_S = 2.0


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
    """Answers by key, each valid while the commit count is what it was before the answer was read
    (and, with max_age_s, no older than that); the least recently used go beyond `size`."""

    def __init__(self, commits: CommitCount, size: int = 256, max_age_s: float | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.commits, self.size, self.max_age_s, self.clock = commits, size, max_age_s, clock
        self._entries: OrderedDict[Hashable, tuple[int, float, T]] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def stamp(self) -> tuple[int, float]:
        """The commit count and time to keep with an answer about to be read."""
        return self.commits.value, self.clock()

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
            if entry is not None and entry[0] == self.commits.value and not self._too_old(entry[1]):
                self._entries.move_to_end(key)
                self.hits += 1
                return entry[2]
            self.misses += 1
            return None

    def put(self, key: Hashable, value: T, stamp: tuple[int, float]) -> None:
        """Keep value as read after `stamp` (the commit count and time taken before the read)."""
        if value is None:
            return        # nothing to answer from (an unknown token): asked again next time
        with self._lock:
            self._entries[key] = (stamp[0], stamp[1], value)
            self._entries.move_to_end(key)
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)

    def _too_old(self, at: float) -> bool:
        return self.max_age_s is not None and self.clock() - at > self.max_age_s


class PolledReads:
    """The caches of what pages poll, over the service's session factories."""

    def __init__(self, *factories: sessionmaker) -> None:
        self.commits = CommitCount(*factories)
        self.tokens: CommitCache = CommitCache(self.commits, size=1024, max_age_s=TOKEN_RECHECK_S)
        self.rig: CommitCache = CommitCache(self.commits, size=1)
        self.job_pages: CommitCache[bytes] = CommitCache(self.commits, size=256)
