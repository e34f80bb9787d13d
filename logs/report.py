"""`rig report RUN.mcap`: the run's figures from its log alone."""

from __future__ import annotations

import os
from collections.abc import Iterable
from typing import Any

import yaml

from logs.reader import Run, read_run
from logs.summary import summarize

MAX_SPOOL_KEY = "max_spool_m"


def _find_key(tree: Any, key: str) -> Any:
    """The first value stored under `key` anywhere in a nested dict/list (depth first)."""
    children: Iterable[Any]
    if isinstance(tree, dict):
        if key in tree:
            return tree[key]
        children = tree.values()
    elif isinstance(tree, list):
        children = tree
    else:
        return None
    for child in children:
        found = _find_key(child, key)
        if found is not None:
            return found
    return None


def max_spool_of(run: Run) -> float | None:
    """max_spool_m from the calibration, else from the logged config (any nesting), else None."""
    value = _find_key(run.calibration, MAX_SPOOL_KEY)
    if value is None and run.config_yaml:
        try:
            value = _find_key(yaml.safe_load(run.config_yaml), MAX_SPOOL_KEY)
        except yaml.YAMLError:
            value = None
    try:
        return float(value) if value is not None else None
    except (TypeError, ValueError):
        return None


def report_run(run: Run, max_spool_m: float | None = None) -> dict:
    figures = summarize(run.cycles, max_spool_m if max_spool_m is not None else max_spool_of(run), run.events, run.stats)
    figures.update(
        {
            "log": run.path,
            "version": run.version,
            "log_complete": run.complete,
            "events": len(run.events),
            "can_frames": len(run.frames),
            "warnings": sum(1 for e in run.events if int(e.level) >= 1 and not e.kind.startswith("trip")),
        }
    )
    figures["log_damage"] = [d.as_dict() for d in run.damage]
    if run.read_error:
        figures["log_damage_line"] = run.read_error
    if run.cycles_expected is not None:
        figures["log_cycles_written"] = run.cycles_expected
    return figures


def report(path: str | os.PathLike, max_spool_m: float | None = None) -> dict:
    """summarize(read_run(path)) plus what the log says about itself."""
    return report_run(read_run(path), max_spool_m)
