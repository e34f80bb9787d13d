"""`rig remote` against a real `rig serve --no-rig` (simulation jobs run, rig jobs wait)."""

from __future__ import annotations

import os

import pytest
from junitparser import JUnitXml

from tests.service.server import Service, rig

pytestmark = pytest.mark.system


def remote(service: Service, role: str | None, *args: str):
    env = {k: v for k, v in os.environ.items() if k != "RIG_TOKEN"}
    if role:
        env["RIG_TOKEN"] = service.tokens[role]
    return rig("remote", service.url, *args, env=env)


def test_submit_wait_gives_the_jobs_exit_code_and_its_junit(service: Service, tmp_path) -> None:
    done = remote(service, "submitter", "submit", "simulate", "--set", "trajectory.duration_s=0.5", "--wait")
    assert done.returncode == 0, done.stderr
    assert "succeeded" in done.stderr
    junit = tmp_path / "out.xml"
    plan = remote(service, "submitter", "submit", "test", "plans/paper.yaml", "--target", "sim", "--only", "eq16",
                  "--wait", "--junit", str(junit))
    assert plan.returncode == 0, plan.stderr
    cases = [case.name for suite in JUnitXml.fromfile(str(junit)) for case in suite]
    assert cases == ["eq16"]
    failing = remote(service, "submitter", "submit", "simulate", "--set", "trajectory.duration_s=0.5",
                     "--set", "safety.following_error_m=1e-9", "--wait")
    assert failing.returncode == 1, failing.stderr           # a trip: 1, as rig simulate says
    listing = remote(service, "viewer", "jobs")
    assert listing.returncode == 0 and len(listing.stdout.strip().splitlines()) == 3


def test_refusals_are_one_line_with_exit_2(service: Service) -> None:
    anonymous = remote(service, None, "jobs")
    assert anonymous.returncode == 2 and "RIG_TOKEN" in anonymous.stderr
    assert len(anonymous.stderr.strip().splitlines()) == 1
    forbidden = remote(service, "submitter", "submit", "run", "--duration", "1")
    assert forbidden.returncode == 2 and "403" in forbidden.stderr and "operator" in forbidden.stderr
    bad = remote(service, "operator", "submit", "run", "--set", "controller.nmae=eq19")
    assert bad.returncode == 2 and "controller.nmae" in bad.stderr
    assert service.tokens["operator"] not in bad.stderr
    queued = remote(service, "operator", "submit", "run", "--duration", "1")
    job = queued.stdout.strip()
    cancelled = remote(service, "operator", "cancel", job)
    assert cancelled.returncode == 0 and "cancelled" in cancelled.stderr
    assert remote(service, "operator", "show", job).returncode == 0
    gone = rig("remote", "http://127.0.0.1:1", "jobs", env={**os.environ, "RIG_TOKEN": "x"})
    assert gone.returncode == 2 and len(gone.stderr.strip().splitlines()) == 1
