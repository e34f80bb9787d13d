"""The run figures on columns whose answers are known by construction."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from logs.record import Event, EventLevel, LoopStats
from logs.report import report
from logs.summary import SUMMARY_KEYS, format_summary, summarize
from logs.writer import InProcessLogWriter
from tests.logs.synthetic import make_record

N = 1000
DT = 1e-3


def _columns() -> dict[str, np.ndarray]:
    t = np.arange(N) * DT
    theta1 = np.sin(t)
    measured = theta1.copy()
    measured[: N // 2] += 0.002  # +2 mm error in the first half, none in the second
    truth = np.full(N, np.nan)
    truth[N // 2 :] = theta1[N // 2 :] - 0.004  # simulation truth in the second half: -4 mm
    theta2 = np.full(N, 0.01)
    theta2[:100] = 0.0  # no motion asked for: never stuck
    velocity = np.full(N, 0.01)
    velocity[:300] = 0.0  # cycles 100..299 are stuck: 200 cycles
    sent_a = np.full(N, 0.5e-3)
    sent_a[:250] = -1e-3  # 25 % of cycles at the (negative) limit
    lateness = np.linspace(0.0, 1e-3, N)
    return {
        "cycle": np.arange(N), "t_s": t, "theta1_m": theta1, "theta2_mps": theta2,
        "position_m": measured, "true_position_m": truth, "velocity_mps": velocity,
        "true_velocity_mps": np.full(N, np.nan), "sent_a_m": sent_a, "sent_b_m": np.full(N, np.nan),
        "lateness_s": lateness, "compute_s": np.full(N, 2e-5),
        "overrun": np.arange(N) % 100 == 0, "frames_missing": np.where(np.arange(N) % 250 == 0, 3, 0),
    }


def test_figures_match_the_construction():
    events = [
        Event(0.1, EventLevel.INFO, "state", "RUN"),
        Event(0.9, EventLevel.ERROR, "trip_following_error", "following error too large"),
    ]
    stats = [LoopStats(0.5, bus_load=0.2), LoopStats(1.0, bus_load=0.4), LoopStats(1.0)]
    s = summarize(_columns(), 1e-3, events, stats)
    assert set(s) == set(SUMMARY_KEYS)
    assert s["cycles"] == N
    assert s["simulated_s"] == pytest.approx((N - 1) * DT)
    assert s["max_abs_error_m"] == pytest.approx(0.004)
    assert s["rms_error_m"] == pytest.approx(math.sqrt((0.002**2 + 0.004**2) / 2))
    assert s["max_abs_velocity_error_mps"] == pytest.approx(0.01)
    assert s["stuck_time_s"] == pytest.approx(200 * DT)
    assert s["valve_saturated_fraction"] == pytest.approx(0.25)
    assert s["lateness_p50_s"] == pytest.approx(np.percentile(np.linspace(0, 1e-3, N), 50))
    assert s["lateness_max_s"] == pytest.approx(1e-3)
    assert s["lateness_p50_s"] < s["lateness_p99_s"] < s["lateness_p999_s"] < s["lateness_max_s"]
    assert s["compute_p99_s"] == pytest.approx(2e-5)
    assert s["overruns"] == 10
    assert s["frames_lost"] == 12
    assert s["slots_skipped"] == 0
    assert s["bus_load"] == pytest.approx(0.3)
    assert s["trips"] == ["following error too large"]
    json.dumps(s, allow_nan=False)  # valid JSON: no nan anywhere


def test_skipped_slots_are_counted_from_the_cycle_numbers():
    columns = _columns()
    columns["cycle"] = np.concatenate([np.arange(100), np.arange(103, N + 3)])   # 3 slots left out once
    assert summarize(columns, 1e-3)["slots_skipped"] == 3


def test_missing_figures_are_none_not_nan():
    cols = {"t_s": np.arange(10) * DT, "position_m": np.full(10, np.nan), "theta1_m": np.zeros(10)}
    s = summarize(cols, None)
    assert s["max_abs_error_m"] is None and s["valve_saturated_fraction"] is None and s["bus_load"] is None
    json.dumps(s, allow_nan=False)
    empty = summarize({"t_s": np.array([])}, 1e-3)
    assert empty["cycles"] == 0 and empty["simulated_s"] == 0.0
    with pytest.raises(ValueError, match="t_s"):
        summarize({}, 1e-3)


def test_format_summary_is_an_aligned_table():
    s = summarize(_columns(), 1e-3, [Event(0.9, EventLevel.ERROR, "trip_x", "why")], [])
    s["wall_s"] = 1.5
    text = format_summary(s)
    lines = text.splitlines()
    assert len(lines) == len(s)
    assert any(line.startswith("max |position error|") and "4 mm" in line for line in lines)
    assert any("valve saturated" in line and "25 %" in line for line in lines)
    assert any(line.startswith("trips") and "why" in line for line in lines)
    assert any(line.startswith("bus load") and "n/a" in line for line in lines)
    value_columns = {line.index(line.split()[-2]) + len(line.split()[-2]) for line in lines if line.endswith(" mm")}
    assert len(value_columns) == 1  # right-aligned values


def test_report_reads_max_spool_from_the_logged_config(tmp_path):
    path = tmp_path / "run.mcap"
    rng = np.random.default_rng(0)
    records = [make_record(i, rng) for i in range(50)]
    for r in records[:10]:
        r.sent_a_m = 1e-3
    for r in records[10:]:
        r.sent_a_m, r.sent_b_m = 0.0, 0.0
    config = "valve:\n  layout: five_port\n  max_spool_m: 0.001\n"
    with InProcessLogWriter.open(path, config, {}, "v1", {}) as writer:
        for r in records:
            writer.write_cycle(r)
        writer.write_event(Event(0.02, EventLevel.ERROR, "trip_estop", "e-stop pressed"))
    figures = report(path)
    assert figures["valve_saturated_fraction"] == pytest.approx(10 / 50)
    assert figures["trips"] == ["e-stop pressed"]
    assert figures["cycles"] == 50 and figures["log_complete"] and figures["version"] == "v1"


def test_table_says_which_real_time_options_were_refused():
    table = format_summary({"cycles": 3, "realtime": {"sched_fifo": True, "cpu_affinity": False,
                                                      "memory_locked": None, "gc": "frozen"}})
    assert "sched fifo yes, cpu affinity REFUSED, memory locked not asked, gc frozen" in table


def test_the_approach_is_reported_apart_and_tracking_figures_ignore_it() -> None:
    from logs.record import LoopState

    n_approach = 300
    t = (np.arange(n_approach + N) - n_approach) * DT            # the approach before t = 0
    theta1 = np.where(t < 0, -0.5 + 0.5 * (t / t[0]), 0.0)        # from 0.0 to -0.5 m, then hold
    position = theta1.copy()
    position[:n_approach] += 0.010                                # 10 mm behind while approaching
    position[n_approach:] += 0.001                                # 1 mm off while tracking
    state = np.where(t < 0, int(LoopState.APPROACH), int(LoopState.RUN))
    cycles = {"cycle": np.arange(t.size), "t_s": t, "theta1_m": theta1, "position_m": position, "state": state}
    summary = summarize(cycles, max_spool_m=1e-3)
    assert summary["cycles"] == N and summary["max_abs_error_m"] == pytest.approx(0.001)
    approach = summary["approach"]
    assert approach["cycles"] == n_approach and approach["duration_s"] == pytest.approx(n_approach * DT)
    assert approach["from_m"] == pytest.approx(0.0) and approach["to_m"] == pytest.approx(-0.5 + 0.5 / n_approach)
    assert approach["max_abs_error_m"] == pytest.approx(0.010)
    assert "approach" in format_summary(summary) and "from +0.0000 m to" in format_summary(summary)
    without = summarize({k: v[n_approach:] for k, v in cycles.items()}, max_spool_m=1e-3)
    assert without["approach"] is None and "approach" in SUMMARY_KEYS
