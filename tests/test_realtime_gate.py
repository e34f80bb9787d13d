"""The real-time gate's own judgement (tests/realtime_gate.py): what it measures and when it excuses."""

from __future__ import annotations

from tests import realtime_gate
from tests.realtime_gate import Probe


def test_the_probe_measures_fractions_of_this_machine() -> None:
    measured = realtime_gate.probe()
    assert 0.0 <= measured.late_fraction <= 1.0 and 0.0 <= measured.steal_fraction <= 1.0
    assert measured.p99_s >= 0.0
    assert "stolen by the hypervisor" in measured.line()


def test_real_time_needs_few_late_wake_ups_and_little_stolen_cpu() -> None:
    assert Probe(0.0, 1e-4, 0.0).real_time
    assert Probe(0.019, 9e-4, 0.049).real_time
    assert not Probe(0.06, 2.7e-3, 0.0).real_time          # what this VM showed in a slow phase
    assert not Probe(0.0, 1e-4, 0.12).real_time


def test_a_failure_stands_unless_the_machine_was_measured_slow(monkeypatch) -> None:
    monkeypatch.setattr(realtime_gate, "probe", lambda: Probe(0.0, 1e-4, 0.0))
    assert realtime_gate.excuse_for_failure(0.01) is None
    assert realtime_gate.excuse_for_failure(0.2) is None        # robbed while it loaded the CPUs: no excuse
    monkeypatch.setattr(realtime_gate, "probe", lambda: Probe(0.3, 5e-3, 0.0))
    assert "right after it" in (realtime_gate.excuse_for_failure(0.0) or "")
    monkeypatch.setenv("RIG_REALTIME_GATE", "off")
    assert realtime_gate.excuse_for_failure(0.9) is None


def test_stolen_time_is_read_from_proc_stat() -> None:
    stolen, total = realtime_gate.cpu_times()
    assert 0 <= stolen <= total
    assert 0.0 <= realtime_gate.stolen_since((stolen, total)) <= 1.0
