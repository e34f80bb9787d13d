"""The GitHub workflow for users: actionlint-clean, and it runs what the README says on vcan0."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
WORKFLOW = ROOT / ".github" / "workflows" / "ci.yml"


def actionlint(path: Path) -> subprocess.CompletedProcess:
    done = subprocess.run([str(ROOT / "tools" / "actionlint"), str(path)], capture_output=True, text=True,
                          timeout=300, cwd=ROOT)
    if done.returncode == 3:
        pytest.skip(f"actionlint unavailable here: {done.stderr.strip()}")
    return done


def test_workflow_is_actionlint_clean() -> None:
    done = actionlint(WORKFLOW)
    assert done.returncode == 0, done.stdout + done.stderr


def test_actionlint_finds_a_broken_workflow(tmp_path: Path) -> None:
    broken = tmp_path / "broken.yml"
    broken.write_text(WORKFLOW.read_text().replace("runs-on:", "runs_on:").replace("${{ github.ref }}",
                                                                                     "${{ github.nope( }}"))
    done = actionlint(broken)
    assert done.returncode == 1 and "runs_on" in done.stdout, done.stdout + done.stderr


def test_workflow_loads_vcan_runs_both_plans_on_it_and_uploads_the_results() -> None:
    steps = yaml.safe_load(WORKFLOW.read_text())["jobs"]["test"]["steps"]
    scripts = "\n".join(step.get("run", "") for step in steps)
    for needed in ("linux-modules-extra-$(uname -r)", "modprobe vcan", "ip link add dev vcan0 type vcan",
                   "./test -m \"not vcan\"", "rig test plans/paper.yaml --target emulator",
                   "rig test plans/faults.yaml --target emulator", "--set can.channel=vcan0", "--junit", "--report"):
        assert needed in scripts, needed
    upload = next(step for step in steps if step.get("uses", "").startswith("actions/upload-artifact"))
    assert upload["if"] == "always()" and upload["with"]["path"] == "artifacts/"
