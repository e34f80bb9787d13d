"""The Foxglove layout shipped with the package names only topics and fields the run logs have."""

from __future__ import annotations

import fnmatch
import json
import re
import tomllib
from importlib import resources
from pathlib import Path

import pytest

from logs.reader import read_run
from logs.schema import CAN_TOPIC, CYCLE_TOPIC, EVENTS_TOPIC
from rig.cli import main

ROOT = Path(__file__).resolve().parents[2]
LAYOUT = "foxglove_layout.json"


@pytest.fixture(scope="module")
def layout() -> dict:
    return json.loads(resources.files("logs").joinpath(LAYOUT).read_text())


@pytest.fixture(scope="module")
def schemas(tmp_path_factory) -> dict[str, set[str]]:
    """topic -> field names, from a real log's own schemas."""
    log = tmp_path_factory.mktemp("foxglove") / "run.mcap"
    assert main(["simulate", "configs/paper.yaml", "--set", "trajectory.duration_s=0.05", "--log", str(log)]) == 0
    run = read_run(log)
    return {topic: {line.split()[1] for line in text.splitlines() if line.strip()} for topic, text in run.schemas.items()}


def _panels(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _panels(node["first"]) + _panels(node["second"])


def test_every_panel_is_laid_out_once(layout: dict) -> None:
    placed = _panels(layout["layout"])
    assert sorted(placed) == sorted(layout["configById"]) and len(set(placed)) == len(placed)
    kinds = {panel.split("!")[0] for panel in placed}
    assert {"Plot", "Table", "RawMessages"} <= kinds


def test_plots_name_fields_of_the_logs_topics_or_of_the_script(layout: dict, schemas: dict[str, set[str]]) -> None:
    scripts = layout["userNodes"].values()
    outputs = {}
    for script in scripts:
        output = re.search(r'export const output = "([^"]+)"', script["sourceCode"]).group(1)
        outputs[output] = set(re.findall(r"(\w+): number", script["sourceCode"]))
        for topic in re.search(r"export const inputs = \[([^\]]*)\]", script["sourceCode"]).group(1).split(","):
            topic = topic.strip().strip('"')
            read = set(re.findall(r"event\.message\.(\w+)", script["sourceCode"]))
            assert topic in schemas and read <= schemas[topic], (topic, read - schemas.get(topic, set()))
    wanted = set()
    for panel, config in layout["configById"].items():
        for path in config.get("paths", []):
            topic, field = path["value"].rsplit(".", 1)
            known = schemas.get(topic) or outputs.get(topic)
            assert known is not None and field in known, (panel, path["value"])
            wanted.add(field)
    assert {"position_m", "theta1_m", "pressure_a_pa", "pressure_b_pa", "command_a_m", "error_m"} <= wanted


def test_events_and_raw_can_panels_read_the_logs_topics(layout: dict, schemas: dict[str, set[str]]) -> None:
    topics = {config["topicPath"] for config in layout["configById"].values() if "topicPath" in config}
    assert topics == {EVENTS_TOPIC, CAN_TOPIC} and topics <= set(schemas) and CYCLE_TOPIC in schemas


def test_the_layout_is_package_data() -> None:
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    patterns = pyproject["tool"]["setuptools"]["package-data"]["logs"]
    assert any(fnmatch.fnmatch(LAYOUT, pattern) for pattern in patterns)
    assert (ROOT / "logs" / LAYOUT).is_file()
