"""The pages' read-only routes (rig/service/pages_api.py) against a real `rig serve --no-rig`."""

from __future__ import annotations

import pytest

from rig.service.pages_api import calibration_values
from rig.service.scheduler import FINAL
from tests.service.server import Service, wait_job

pytestmark = pytest.mark.system


def test_me_choices_and_the_refusals(service: Service) -> None:
    viewer = service.client("viewer")
    assert viewer.get("/api/me").json()["role"] == "viewer"
    assert service.client(None).get("/api/me").status_code == 401
    choices = viewer.get("/api/choices").json()
    assert "plans/paper.yaml" in choices["plans"] and "valve" in choices["steps"]
    assert viewer.get("/api/calibrations").json() == {"calibrations": []}
    assert viewer.get("/api/jobs/999/review/run.mcap").status_code == 404          # no such job
    assert viewer.get("/api/jobs/999/series/run.mcap").status_code == 404
    assert viewer.get("/viewer/../rig.db").status_code == 404                      # only the viewer's own files
    assert viewer.get("/viewer/index.html").status_code == 404


def test_a_simulated_job_s_recording_as_plots_and_as_an_rrd(service: Service) -> None:
    submitter = service.client("submitter")
    job = submitter.post("/api/jobs", json={"kind": "simulate", "set": ["trajectory.duration_s=0.5"]}).json()
    done = wait_job(submitter, job["id"], FINAL)
    assert done["state"] == "succeeded", done
    names = [a["name"] for a in done["artifacts"]]
    mcap = next(n for n in names if n.endswith(".mcap"))
    series = submitter.get(f"/api/jobs/{job['id']}/series/{mcap}?points=100").json()
    assert series["fields"][:3] == ["t_s", "reference_m", "position_m"]
    assert 50 <= len(series["samples"]) <= 100 and series["cycles"] > 100
    rrd = submitter.get(f"/api/jobs/{job['id']}/review/{mcap}")
    assert rrd.status_code == 200 and rrd.content[:4] == b"RRF2"
    assert submitter.get(f"/api/jobs/{job['id']}/review/config.yaml").status_code == 404   # not a recording
    assert submitter.get(f"/api/jobs/{job['id']}/review/..%2F..%2Frig.db.mcap").status_code == 404


def test_calibration_values_are_the_overlay_s_numbers_as_config_keys(tmp_path) -> None:
    path = tmp_path / "calibration.yaml"
    path.write_text("plant:\n  mass_kg: 9.9\n  friction: {coulomb_n: 20.5, static_profile: [[0.0, 1.0]]}\n"
                    "  valve: {null_offset_m: 2.0e-06, layout: five_port}\ncommissioning: {valve: {date: x, n: 3}}\n")
    assert calibration_values(path) == {"plant.mass_kg": 9.9, "plant.friction.coulomb_n": 20.5,
                                        "plant.valve.null_offset_m": 2e-06}
    path.write_text(": not yaml [")
    assert calibration_values(path) == {}
    assert calibration_values(tmp_path / "missing.yaml") == {}
