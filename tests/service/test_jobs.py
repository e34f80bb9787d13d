"""A job request validated as the command would validate it: what the store keeps (no service, no child)."""

from __future__ import annotations

from pydantic import TypeAdapter

from rig.service.jobs import JobRequest, prepare
from tests.service.server import ROOT

CONFIG = ROOT / "configs" / "paper.yaml"


def prepared(**request):
    return prepare(TypeAdapter(JobRequest).validate_python(request), CONFIG, ROOT)


def test_a_plan_with_real_time_cases_on_the_emulator_is_marked_to_run_alone() -> None:
    assert prepared(kind="test", plan="plans/faults.yaml", target="emulator").request["_realtime"] is True
    lockstep_only = prepared(kind="test", plan="plans/faults.yaml", target="emulator", only=["stuck_*"])
    assert lockstep_only.request["_realtime"] is False
    assert prepared(kind="test", plan="plans/faults.yaml", target="sim").request["_realtime"] is False


def test_the_controller_is_named_with_its_friction_compensation() -> None:
    assert prepared(kind="simulate").controller == "eq16"
    assert prepared(kind="simulate", set=["controller.friction_compensation=observer"]).controller == "eq16 + observer"
    assert prepared(kind="run", duration_s=1, set=["controller.name=eq24",
                                                   "controller.friction_compensation=true"]).controller == "eq24 + paper"
