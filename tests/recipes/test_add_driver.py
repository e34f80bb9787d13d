"""CONTRIBUTING.md "Add a device driver", done in a copy of the tree: a toy valve driver is one class
(its own file in drivers/) and one row of drivers/catalogue.py; the config then takes it for
`devices.valve_a.driver`, `rig run` drives the valve through it against the emulator (which
impersonates it by the row's counterpart), and a role it is not for is refused naming the choices."""

from __future__ import annotations

from pathlib import Path

from tests.recipes.tree import Copy

TOY_DRIVER = '''"""A valve amplifier that counts the setpoint frames it makes (a toy driver of CONTRIBUTING.md)."""

from __future__ import annotations

import can

from drivers.devices import ValveAmplifier


class CountingValve(ValveAmplifier):
    sent = 0     # every instance's setpoint frames, for the recipe test to read

    def setpoint_frame(self, spool_m: float, *, enable: bool = True, fault_reset: bool = False) -> can.Message:
        CountingValve.sent += 1
        return super().setpoint_frame(spool_m, enable=enable, fault_reset=fault_reset)
'''

ANCHOR = "DRIVERS: tuple[Driver, ...] = (\n"
ROW = '''    Driver("counting", VALVE_ROLES, "drivers.counting_valve:CountingValve", "valve_cia408.eds", "valve_amplifier"),
'''


def test_a_new_valve_driver_is_one_class_and_one_row(tmp_path: Path) -> None:
    tree = Copy(tmp_path / "tree")
    tree.write("drivers/counting_valve.py", TOY_DRIVER)
    tree.edit("drivers/catalogue.py", ANCHOR, ROW)
    assert tree.touched == {"drivers/counting_valve.py", "drivers/catalogue.py"}   # the recipe's two files

    out = tree.python('''
from drivers.counting_valve import CountingValve
from rig import build
from rig.config import ConfigError, load_config
from tests.recipes.emulated import emulated_config, run_on_emulator

config = emulated_config("devices.valve_a.driver=counting")
rig = build.can_rig(config)
assert type(rig.valves[0]) is CountingValve, type(rig.valves[0])
rig.close()
outcome = run_on_emulator(config)
assert outcome.trip is None, outcome.trip
assert CountingValve.sent >= outcome.summary["cycles"] > 100, (CountingValve.sent, outcome.summary["cycles"])
print("sent", CountingValve.sent)

try:
    emulated_config("devices.encoder.driver=counting")
except ConfigError as exc:
    print("refused", exc)
''')
    sent, refused = (line for line in out.splitlines() if line.startswith(("sent ", "refused ")))
    assert sent.startswith("sent ")
    assert "devices.encoder.driver" in refused and "counting is not a driver for the encoder" in refused
    assert "cia406 or dbc" in refused
