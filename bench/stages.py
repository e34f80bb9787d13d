"""Stage timers for the benchmarks' "where a cycle goes" tables: no change to the code measured."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


def stage_timer(stages: dict[str, list[float]], name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    """fn, timing each call into stages[name] (a perf_counter pair: ~0.1 us a call)."""
    samples = stages.setdefault(name, [])
    perf = time.perf_counter

    def timed(*args: Any, **kwargs: Any) -> Any:
        started = perf()
        out = fn(*args, **kwargs)
        samples.append(perf() - started)
        return out
    return timed
