"""Which rig wrote it: `rig --version`, and the version in calibration files, JUnit and reports."""

from __future__ import annotations

import pytest

from rig import cli
from rig.commission import calibration
from rig.run_log import software_version
from rig.testplan.junit import junit_xml
from rig.testplan.report import write_report
from rig.testplan.verdict import CaseResult


def test_version_option_prints_the_installed_version(capsys) -> None:
    with pytest.raises(SystemExit) as done:
        cli.main(["--version"])
    assert done.value.code == 0
    printed = capsys.readouterr().out.strip()
    assert printed == f"rig {software_version()}" and printed != "rig unknown"

def test_each_commissioning_step_records_the_version_that_measured_it(tmp_path) -> None:
    path = tmp_path / "rig.calibration.yaml"
    merged = calibration.merge_step(path, "valve", {"plant": {"valve": {"dead_band_m": 2e-5}}}, {"date": "today"})
    assert merged["commissioning"]["valve"]["rig_version"] == software_version()
    assert calibration.read(path)["commissioning"]["valve"]["rig_version"] == software_version()

def test_junit_and_html_report_carry_the_version(tmp_path) -> None:
    results = [CaseResult(name="eq16", scenario="eq16", index=0, target="sim")]
    tree = junit_xml("paper", "sim", results, wall_s=1.0)
    props = {p.get("name"): p.get("value") for p in tree.getroot().iter("property")}
    assert props["rig_version"] == software_version()
    index = write_report(tmp_path / "report", "paper", "sim", results, wall_s=1.0)
    assert f"rig {software_version()}" in index.read_text()
