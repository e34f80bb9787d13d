"""bench/sim_digest.py, the no-behaviour-change check: what it hashes and what it leaves out."""

from __future__ import annotations

import math
from dataclasses import replace

from bench.sim_digest import WALL_CLOCK_FIELDS, digest
from logs.record import CycleRecord


def test_a_changed_bit_of_a_model_field_changes_the_digest_and_wall_clock_fields_do_not() -> None:
    records = [CycleRecord(cycle=i, t_s=i * 1e-3, position_m=0.0, command_a_m=1e-4) for i in range(3)]
    base, count = digest(records)
    assert count == 3
    assert digest([replace(r) for r in records])[0] == base
    assert digest(records[:2] + [replace(records[2], position_m=-0.0)])[0] != base      # the sign bit counts
    assert digest(records[:2] + [replace(records[2], command_a_m=math.nextafter(1e-4, 1.0))])[0] != base
    assert digest(records[::-1])[0] != base
    timed = [replace(r, compute_s=0.5, io_out_s=0.1, control_s=0.2, overrun=True) for r in records]
    assert digest(timed)[0] == base
    assert WALL_CLOCK_FIELDS == {"compute_s", "io_out_s", "control_s", "overrun"}
