"""CONTRIBUTING.md "Add a log sink", done in a copy of the tree: a toy sink (one file) added in
build.sinks (one line) gets every cycle in `rig simulate` and in `rig run` (against the emulator)."""

from __future__ import annotations

from pathlib import Path

from tests.recipes.tree import Copy

TOY_SINK = '''"""Every cycle's time and position as CSV beside the run's MCAP log (a toy sink of CONTRIBUTING.md)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from logs.record import CanFrame, CycleRecord, Event, LoopStats


class CycleCsv:
    failed: str | None = None

    def __init__(self, path: Path) -> None:
        self._file = path.open("w")
        self._file.write("t_s,position_m\\n")

    def write_cycle(self, record: CycleRecord, frames: Sequence[CanFrame] = ()) -> None:
        self._file.write(f"{record.t_s!r},{record.position_m!r}\\n")

    def write_event(self, event: Event) -> None:
        pass

    def write_stats(self, stats: LoopStats) -> None:
        pass

    def close(self) -> None:
        self._file.close()
'''

# In rig/build.py: sinks(), once the log is chosen: beside every log, its CSV.
ANCHOR = "    chosen: list[Sink] = [log] if log is not None else []\n"
REGISTER = '''    if log_path is not None:
        from logs.cycle_csv import CycleCsv

        chosen.append(CycleCsv(log_path.with_suffix(".csv")))
'''

CHECK = '''
import csv
from pathlib import Path

import numpy as np

from logs.reader import read_run

def rows(log):
    with log.with_suffix(".csv").open() as f:
        return [(float(r["t_s"]), float(r["position_m"])) for r in csv.DictReader(f)]

def same_cycles(log):
    run = read_run(log)
    got = rows(log)
    assert len(got) == run.n_cycles > 100, (len(got), run.n_cycles)
    np.testing.assert_array_equal([t for t, _ in got], run.cycles["t_s"])
    np.testing.assert_array_equal([x for _, x in got], run.cycles["position_m"])   # nan where nothing measured
    return len(got)
'''


def test_a_new_sink_gets_every_cycle_in_simulate_and_run(tmp_path: Path) -> None:
    tree = Copy(tmp_path / "tree")
    tree.write("logs/cycle_csv.py", TOY_SINK)
    tree.edit("rig/build.py", ANCHOR, REGISTER)
    assert tree.touched == {"logs/cycle_csv.py", "rig/build.py"}     # the recipe's two files

    out = tree.python(CHECK + f'''
from rig.cli import main
log = Path({str(tmp_path / "sim.mcap")!r})
assert main(["simulate", "configs/paper.yaml", "--log", str(log), "--set", "trajectory.hold_s=0"]) == 0
print("csv-rows simulate", same_cycles(log))

from tests.recipes.emulated import emulated_config, run_on_emulator
log = Path({str(tmp_path / "run.mcap")!r})
outcome = run_on_emulator(emulated_config(), log_path=log)
assert outcome.trip is None, outcome.trip
print("csv-rows run", same_cycles(log))
''')
    counted = [line.split()[1] for line in out.splitlines() if line.startswith("csv-rows ")]
    assert counted == ["simulate", "run"], out
