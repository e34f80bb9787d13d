"""The import layers of DESIGN.md are enforced: `lint-imports` (run by ./test via tools/check) passes on a
copy of the tree, and fails on the same copy with one forbidden import added, for each contract in
pyproject.toml (each violation its own copy, each naming the contract it breaks)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rig", "drivers", "controllers", "plant_emulator", "logs", "pneumatics")
LINT_IMPORTS = Path(sys.executable).parent / "lint-imports"
CONTRACTS = {c["name"]: c for c in tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]}
PHYSICS = "the physics never imports a CAN library, the emulator's node, drivers, rig, logs or the controllers"
NODE = "the emulator's node never imports rig or logs"
TYPES_ONLY = "drivers, logs and the emulator import nothing of the controllers but controllers.types"

# (module file that gets the import, the import line, the contract it breaks)
VIOLATIONS = [
    ("controllers/types.py", "from rig import config", "controllers import nothing of ours but their own and pneumatics"),
    ("pneumatics/cylinder.py", "import controllers.types", "pneumatics import nothing of ours"),
    ("plant_emulator/node.py", "from rig import config", NODE),
    ("plant_emulator/node_devices.py", "import logs.record", NODE),
    ("plant_emulator/model.py", "import canopen", PHYSICS),
    ("plant_emulator/plant.py", "import can", PHYSICS),
    ("plant_emulator/faults.py", "import plant_emulator.node_time", PHYSICS),
    ("plant_emulator/sensors.py", "import drivers.protocol", PHYSICS),
    ("drivers/health.py", "import controllers.registry", TYPES_ONLY),
    ("logs/record.py", "import controllers.registry", TYPES_ONLY),
    ("plant_emulator/node.py", "import controllers.registry", TYPES_ONLY),
    ("drivers/health.py", "import rig.config", "drivers never import rig, logs or the emulator"),
    ("logs/record.py", "import drivers.protocol", "logs never import rig, drivers or the emulator"),
]


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tree = tmp_path_factory.mktemp("layers")
    shutil.copy(ROOT / "pyproject.toml", tree)
    for package in PACKAGES:
        shutil.copytree(ROOT / package, tree / package, ignore=shutil.ignore_patterns("__pycache__"))
    return tree


def _lint_imports(tree: Path) -> tuple[int, str]:
    """Exit code and report (whitespace collapsed: the report wraps long contract names)."""
    # Run from the copy: import-linter puts the working directory first on the path.
    done = subprocess.run([str(LINT_IMPORTS), "--no-cache"], cwd=tree, capture_output=True, text=True, timeout=300)
    return done.returncode, " ".join((done.stdout + done.stderr).split())


def test_the_untouched_copy_keeps_every_contract(pristine: Path) -> None:
    code, report = _lint_imports(pristine)
    assert code == 0, report
    assert f"Contracts: {len(CONTRACTS)} kept, 0 broken" in report


def test_every_contract_is_broken_by_some_violation_below() -> None:
    assert {contract for _, _, contract in VIOLATIONS} == set(CONTRACTS)


def test_every_emulator_module_is_in_the_physics_or_the_node_contract() -> None:
    """A new module of plant_emulator/ must join its contract's list, or nothing checks it."""
    physics = set(CONTRACTS[PHYSICS]["source_modules"])
    node = set(CONTRACTS[NODE]["source_modules"])
    modules = {f"plant_emulator.{p.stem}" for p in (ROOT / "plant_emulator").glob("*.py") if p.stem != "__init__"}
    assert node == {m for m in modules if m.split(".")[1].startswith("node")}
    assert physics == modules - node
    assert node <= set(CONTRACTS[PHYSICS]["forbidden_modules"])


@pytest.mark.parametrize(("module", "line", "contract"), VIOLATIONS, ids=[f"{m}:{line}" for m, line, _ in VIOLATIONS])
def test_each_forbidden_import_is_caught(pristine: Path, tmp_path: Path, module: str, line: str, contract: str) -> None:
    tree = tmp_path / "tree"
    shutil.copytree(pristine, tree)
    with (tree / module).open("a") as source:
        source.write(f"\n{line}  # a deliberate layer violation\n")
    code, report = _lint_imports(tree)

    assert code != 0, report
    assert f"{contract} BROKEN" in report
    words = line.split()
    imported = f"{words[1]}.{words[3]}" if words[0] == "from" else words[1]
    assert f"{module.removesuffix('.py').replace('/', '.')} -> {imported}" in report
