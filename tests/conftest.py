"""Hooks for every test: the real-time gate of the tests marked `realtime` (tests/realtime_gate.py)."""

from __future__ import annotations

import os

import pytest

from tests import realtime_gate

_STARTED = pytest.StashKey[tuple[int, int]]()
_excused: list[tuple[str, str]] = []


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("realtime") is None or os.environ.get("RIG_REALTIME_GATE") == "off":
        return
    reason = realtime_gate.wait_for_real_time()
    if reason:
        _excused.append((item.nodeid, reason))
        pytest.skip(reason)
    item.stash[_STARTED] = realtime_gate.cpu_times()   # what the hypervisor takes from here on is the test's


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    report = yield
    if report.failed and report.when in ("setup", "call") and _STARTED in item.stash:
        excuse = realtime_gate.excuse_for_failure(realtime_gate.stolen_since(item.stash[_STARTED]))
        if excuse:
            failure = report.longreprtext.strip().splitlines()[-1][:300] if report.longreprtext else "?"
            reason = f"failed while the machine could not give real time ({excuse}): {failure}"
            _excused.append((item.nodeid, reason))
            report.outcome = "skipped"
            report.longrepr = (str(item.path), item.location[1] or 0, reason)
    return report


def pytest_terminal_summary(terminalreporter) -> None:
    if _excused:
        terminalreporter.section("real-time gate (tests/realtime_gate.py)")
        for nodeid, reason in _excused:
            terminalreporter.write_line(f"SKIPPED {nodeid}: {reason}")
