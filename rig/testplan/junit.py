"""JUnit XML of a plan's verdicts, in the shape CI systems and junitparser read.

One <testsuite> per plan (one <testcase> per case, classname plan.scenario). A
failing case has one <failure> whose message names every failed criterion with
measured value and limit; a case that did not run has an <error>; a case not for
this target is <skipped>. The figures go into <properties> and <system-out>.
"""

from __future__ import annotations

import datetime as dt
import socket
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

from rig.run_log import software_version
from rig.testplan.engine import count
from rig.testplan.verdict import CaseResult, Verdict


def junit_xml(plan_name: str, target: str, results: Sequence[CaseResult], wall_s: float) -> ET.ElementTree:
    counts = count(results)
    suites = ET.Element("testsuites", name=f"rig test {plan_name}", tests=str(counts["tests"]),
                        failures=str(counts["failed"]), errors=str(counts["errors"]),
                        skipped=str(counts["skipped"]), time=f"{wall_s:.3f}")
    suite = ET.SubElement(suites, "testsuite", name=f"{plan_name}.{target}", tests=str(counts["tests"]),
                          failures=str(counts["failed"]), errors=str(counts["errors"]),
                          skipped=str(counts["skipped"]), time=f"{wall_s:.3f}",
                          timestamp=dt.datetime.now().isoformat(timespec="seconds"), hostname=socket.gethostname())
    props = ET.SubElement(suite, "properties")
    ET.SubElement(props, "property", name="target", value=target)
    ET.SubElement(props, "property", name="rig_version", value=software_version())
    for result in results:
        suite.append(_testcase(plan_name, result))
    ET.indent(suites)
    return ET.ElementTree(suites)


def write_junit(path: str | Path, plan_name: str, target: str, results: Sequence[CaseResult], wall_s: float) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    junit_xml(plan_name, target, results, wall_s).write(path, encoding="utf-8", xml_declaration=True)
    return path


def _testcase(plan_name: str, result: CaseResult) -> ET.Element:
    case = ET.Element("testcase", classname=f"{plan_name}.{result.scenario}", name=result.name,
                      time=f"{result.wall_s:.3f}")
    if result.verdict == Verdict.SKIPPED:
        ET.SubElement(case, "skipped", message=result.skipped or "skipped")
    elif result.verdict == Verdict.ERROR:
        error = ET.SubElement(case, "error", message=(result.error or "error").splitlines()[0], type="RunError")
        error.text = "\n".join(filter(None, [result.error, result.output]))
    elif result.verdict == Verdict.FAIL:
        failed = result.failed_checks
        failure = ET.SubElement(case, "failure", type="CriterionFailed",
                                message="; ".join(c.describe() for c in failed))
        failure.text = "\n".join(f"{'PASS' if c.passed else 'FAIL'} {c.describe()}" for c in result.checks)
    out = ET.SubElement(case, "system-out")
    out.text = "\n".join([*(f"{'PASS' if c.passed else 'FAIL'} {c.describe()}" for c in result.checks),
                          *([f"log: {result.log_path}"] if result.log_path else []),
                          *([result.output] if result.output else [])])
    if result.summary:
        props = ET.Element("properties")
        case.insert(0, props)
        for key, value in result.matrix_values:
            ET.SubElement(props, "property", name=f"matrix.{key}", value=str(value))
        for key, value in result.summary.items():
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                ET.SubElement(props, "property", name=key, value=repr(value))
        if result.log_path:
            ET.SubElement(props, "property", name="log", value=result.log_path)
    return case
