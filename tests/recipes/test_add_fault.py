"""CONTRIBUTING.md "Add an emulator fault", done in a copy of the tree: a toy fault (a constant offset on
chamber A's pressure reading) is a field of FaultParams with its effect in FaultInjector, and the same
key in the config's emulator.faults; the emulator then applies it in a `rig run` against it."""

from __future__ import annotations

from pathlib import Path

from tests.recipes.tree import Copy

FAULTS = "plant_emulator/faults.py"
FIELD_ANCHOR = "    reversed_valve: bool = False\n"
FIELD = "    pressure_a_bias_pa: float = 0.0\n"
DOC_ANCHOR = "        spool moves opposite to every setpoint (a commissioning error to catch).\n"
DOC = "    pressure_a_bias_pa: a constant offset on chamber A's pressure reading.\n"
# The node asks the injector for the extra on each pressure reading: the offset joins it there.
EFFECT_ANCHOR = "    def extra_pressure_noise(self) -> tuple[float, float, float]:\n"
EFFECT = '''        a, b, s = self._pressure_noise()
        return (a + self.params.pressure_a_bias_pa, b, s)

    def _pressure_noise(self) -> tuple[float, float, float]:
'''
CONFIG = "rig/config/schema.py"
CONFIG_ANCHOR = "    reversed_valve: bool = False                   # valve wired the other way round (A and B swapped)\n"
CONFIG_FIELD = "    pressure_a_bias_pa: float = Field(0.0, ge=-1e6, le=1e6)   # offset on chamber A's reading\n"


def test_a_new_fault_is_applied_by_the_emulator(tmp_path: Path) -> None:
    tree = Copy(tmp_path / "tree")
    tree.edit(FAULTS, FIELD_ANCHOR, FIELD)
    tree.edit(FAULTS, DOC_ANCHOR, DOC)
    tree.edit(FAULTS, EFFECT_ANCHOR, EFFECT)
    tree.edit(CONFIG, CONFIG_ANCHOR, CONFIG_FIELD)
    assert tree.touched == {FAULTS, CONFIG}

    out = tree.python(f'''
from pathlib import Path
from logs.reader import read_run
from rig.config import ConfigError
from tests.recipes.emulated import emulated_config, run_on_emulator

first = {{}}
for name, sets in (("healthy", []), ("biased", ["emulator.faults.pressure_a_bias_pa=20000"])):
    log = Path({str(tmp_path)!r}) / f"{{name}}.mcap"
    outcome = run_on_emulator(emulated_config(*sets), log_path=log)
    assert outcome.trip is None, outcome.trip
    first[name] = read_run(log).cycles["pressure_a_pa"][0]
print("offset", first["biased"] - first["healthy"])
try:
    emulated_config("emulator.faults.pressure_a_bias_pa=1e9")
except ConfigError as exc:
    print("refused", exc)
''')
    offset, refused = (line for line in out.splitlines() if line.startswith(("offset ", "refused ")))
    # The first cycle samples the same state in both lockstep runs: the readings differ by the offset alone.
    assert abs(float(offset.split()[1]) - 20000.0) < 100.0, offset
    assert "emulator.faults.pressure_a_bias_pa" in refused
