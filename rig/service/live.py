"""The live stream's hub: each running job's current state and last second of cycles, fanned out to
every subscriber (an SSE response) without ever waiting for one: a slow client loses batches, the
scheduler thread that publishes never blocks."""

from __future__ import annotations

import asyncio
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

LATE_JOINER_S = 1.0
SUBSCRIBER_QUEUE = 256


@dataclass
class _Stream:
    state: dict[str, Any] = field(default_factory=dict)
    recent: deque = field(default_factory=deque)          # (monotonic time, cycles message)
    subscribers: list[tuple[asyncio.AbstractEventLoop, asyncio.Queue]] = field(default_factory=list)
    ended: bool = False


class LiveHub:
    def __init__(self) -> None:
        self._streams: dict[int, _Stream] = {}
        self._lock = threading.Lock()

    def _stream(self, job_id: int) -> _Stream:
        stream = self._streams.get(job_id)
        if stream is None:
            stream = self._streams[job_id] = _Stream()
        return stream

    def publish(self, job_id: int, message: dict[str, Any]) -> None:
        now = time.monotonic()
        with self._lock:
            stream = self._stream(job_id)
            if message["type"] == "state":
                stream.state = message
                stream.ended = message.get("final", False)
            elif message["type"] == "cycles":
                stream.recent.append((now, message))
                while stream.recent and stream.recent[0][0] < now - LATE_JOINER_S:
                    stream.recent.popleft()
            subscribers = list(stream.subscribers)
        for loop, queue in subscribers:
            try:
                loop.call_soon_threadsafe(_offer, queue, message)
            except RuntimeError:   # that client's event loop is gone
                pass

    def subscribe(self, job_id: int, loop: asyncio.AbstractEventLoop) -> tuple[asyncio.Queue, list[dict[str, Any]]]:
        """A queue of what comes next, and what a late joiner sees first (state, the last second)."""
        queue: asyncio.Queue = asyncio.Queue(SUBSCRIBER_QUEUE)
        with self._lock:
            stream = self._stream(job_id)
            stream.subscribers.append((loop, queue))
            first = ([stream.state] if stream.state else []) + [m for _, m in stream.recent]
        return queue, first

    def unsubscribe(self, job_id: int, queue: asyncio.Queue) -> None:
        with self._lock:
            stream = self._streams.get(job_id)
            if stream is not None:
                stream.subscribers = [(lp, q) for lp, q in stream.subscribers if q is not queue]

    def forget(self, job_id: int) -> None:
        """A finished job's stream, once its last subscribers had their final state."""
        with self._lock:
            stream = self._streams.get(job_id)
            if stream is not None and not stream.subscribers:
                del self._streams[job_id]


def _offer(queue: asyncio.Queue, message: dict[str, Any]) -> None:
    try:
        queue.put_nowait(message)
    except asyncio.QueueFull:
        if message["type"] != "cycles":   # states and events matter more than one batch of cycles
            try:
                queue.get_nowait()
                queue.put_nowait(message)
            except (asyncio.QueueEmpty, asyncio.QueueFull):
                pass
