"""The emulator's rehearsal before its ready line: a short session through a throwaway node, nothing sent."""

from __future__ import annotations

import gc
import io
from pathlib import Path

from rig.clock import RealtimeReport, settle_gc
from rig.config import load_config
from rig.emulate import build_plant, build_sensors, emulate, node_params
from rig.emulate_warmup import REHEARSED_SYNCS, rehearse

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "emulator-udp.yaml"


def test_the_rehearsal_serves_every_sync_and_moves_the_piston_without_touching_the_real_plant() -> None:
    config = load_config(CONFIG, ["emulator.faults.drop_rate=0.5"])   # the copy runs without the faults
    real = build_plant(config)
    before = real.state
    rehearsal = rehearse(node_params(config), build_plant(config), build_sensors(config), budget_s=60.0)
    assert rehearsal.syncs_served == REHEARSED_SYNCS
    assert rehearsal.travel_m > 1e-3          # the integrator ran on a moving piston
    assert real.state == before and rehearsal.seconds > 0


def test_the_rehearsal_stops_at_its_budget_and_says_so() -> None:
    config = load_config(CONFIG)
    rehearsal = rehearse(node_params(config), build_plant(config), build_sensors(config), budget_s=0.0)
    assert rehearsal.syncs_served == 0
    assert "cut short by the budget" in rehearsal.describe()


def test_the_ready_line_says_how_long_the_warm_up_took_and_its_bound() -> None:
    config = load_config(CONFIG, ["can.interface=virtual", "can.channel=warm-up-ready", "loop.realtime.enabled=false"])
    out = io.StringIO()
    assert emulate(config, duration_s=0.05, out=out) == 0
    ready = out.getvalue().splitlines()[0]
    assert ready.startswith("emulator ready")
    assert "warmed up in " in ready and "(at most 0.5 s)" in ready
    # all of them, or as many as a loaded machine got through in the budget, which the line then says
    assert f"{REHEARSED_SYNCS} SYNCs rehearsed" in ready or "SYNCs rehearsed (cut short by the budget)" in ready, ready


def test_settling_the_gc_collects_the_warm_up_garbage_and_freezes_what_stays() -> None:
    frozen_before = gc.get_freeze_count()
    kept = [[k] for k in range(100)]    # alive after the warm-up
    cycle: list = []
    cycle.append(cycle)                 # garbage only a collection frees
    del cycle
    try:
        settle_gc(RealtimeReport(gc_mode="frozen"))
        assert gc.get_freeze_count() >= frozen_before + len(kept)
        assert gc.collect() == 0
    finally:
        gc.unfreeze()
