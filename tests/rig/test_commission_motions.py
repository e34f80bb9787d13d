"""Commissioning motions as pure controllers: the commands they give each valve."""

from __future__ import annotations

import math

import pytest

from controllers.types import Reference, State, ValveLayout
from rig.commission.motions import ConstantOpening, Hold, Staircase, ValveModel

VALVE = ValveModel(null_offset_m=7e-5, dead_band_m=2e-5, max_spool_m=1e-3)
AT_REST = State(x1=0.0, x2=0.0, x3=3e5, x4=3e5)
NO_REFERENCE = Reference(math.nan, 0.0, 0.0, 0.0)


def flow_opening(command_m: float, valve: ValveModel) -> float:
    """What the valve model of the emulator opens for a command: spool = command + null, minus the band."""
    spool = command_m + valve.null_offset_m
    return math.copysign(max(0.0, abs(spool) - valve.dead_band_m), spool)


@pytest.mark.parametrize("opening", [3e-5, -3e-5, 4e-4])
def test_two_valves_get_the_opening_and_its_mirror_each_compensated(opening: float) -> None:
    motion = ConstantOpening(ValveLayout.TWO_THREE_PORT, VALVE, opening, travel_m=1.0, timeout_s=1.0)
    command_a, command_b = motion.update(0.0, AT_REST, NO_REFERENCE).spool_m
    assert flow_opening(command_a, VALVE) == pytest.approx(opening, abs=1e-12)
    assert flow_opening(command_b, VALVE) == pytest.approx(-opening, abs=1e-12)   # B exhausts while A fills


def test_a_five_port_valve_and_a_hold_at_the_null() -> None:
    (command,) = ConstantOpening(ValveLayout.FIVE_PORT, VALVE, 3e-5, 1.0, 1.0).update(0.0, AT_REST, NO_REFERENCE).spool_m
    assert flow_opening(command, VALVE) == pytest.approx(3e-5, abs=1e-12)
    held = Hold(ValveLayout.TWO_THREE_PORT, VALVE, 0.5).update(0.0, AT_REST, NO_REFERENCE).spool_m
    assert [flow_opening(c, VALVE) for c in held] == [0.0, 0.0]


def test_the_null_search_sends_its_raw_levels_mirrored() -> None:
    """The staircase searches an unknown valve: its levels go out as they are (B: mirrored)."""
    stairs = Staircase(ValveLayout.TWO_THREE_PORT, [-1e-4, 0.0, 1e-4], dwell_s=0.1, settle_s=0.05,
                       rate_threshold_pas=1e3, sign=1.0)
    assert stairs.update(0.0, AT_REST, NO_REFERENCE).spool_m == (-1e-4, 1e-4)
