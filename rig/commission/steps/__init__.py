"""The commissioning steps: bus, sensors, valve, stroke, friction, tune (one module each).

Each step runs its motions through the session (the ordinary loop and safety),
analyses the records with `identify`, and returns a StepResult: the overlay in
the config's own key names, the measurements behind it (`commissioning.<step>`),
and the tables and plots of the report. A step that cannot go on raises
CommissionError with one line saying why and what to change; the valve is
already safe by then (every motion ends with the loop's safe path). Every number
of the procedure is a Settings field (commissioning.settings.*).
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Callable

from rig.commission.session import Session
from rig.commission.steps.bus import step_bus
from rig.commission.steps.common import Plot, StepResult
from rig.commission.steps.friction import step_friction
from rig.commission.steps.sensors import step_sensors
from rig.commission.steps.settings import Settings
from rig.commission.steps.stroke import step_stroke
from rig.commission.steps.tune import step_tune, verification_trajectory
from rig.commission.steps.valve import step_valve

__all__ = ["STEPS", "Plot", "Settings", "StepResult", "run_step", "verification_trajectory"]

_STEPS: dict[str, Callable[[Session, Settings], StepResult]] = {
    "bus": step_bus, "sensors": step_sensors, "valve": step_valve, "stroke": step_stroke,
    "friction": step_friction, "tune": step_tune}
STEPS = tuple(_STEPS)


def run_step(name: str, session: Session) -> StepResult:
    settings = Settings.from_config(session.config)
    result = _STEPS[name](session, settings)
    result.measurements.setdefault("date", dt.datetime.now(dt.UTC).isoformat(timespec="seconds"))
    return result
