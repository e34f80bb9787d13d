"""CONTRIBUTING.md's "Add a control law", done on a copy of the tree: a toy law is one new module and one
row in controllers/registry.py; `rig simulate --set controller.name=toy` then runs it, its own parameter
is controller.toy.* with the bounds it declares, and the layers still hold."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
COPIED = ("rig", "drivers", "controllers", "plant_emulator", "logs", "pneumatics", "configs")
LINT_IMPORTS = Path(sys.executable).parent / "lint-imports"

# Step 1: the law and its parameter dataclass, in a module of its own.
TOY_LAW = '''\
"""A toy law: proportional on the position error and on the velocity error."""

from __future__ import annotations

from dataclasses import dataclass

from ._common import saturate
from .params import check_params, param
from .types import Command, CylinderParams, Reference, State, ValveLayout


@dataclass(frozen=True, slots=True)
class ToyParams:
    gain_m_per_m: float = param(0.02, gt=0.0, le=1.0, doc="spool metres per metre of position error")
    damping_s: float = param(0.01, ge=0.0, le=1.0, doc="spool metres per m/s of velocity error")

    def __post_init__(self) -> None:
        check_params(self)


class Toy:
    def __init__(self, cylinder: CylinderParams, params: ToyParams) -> None:
        self.layout = cylinder.layout
        self.params = params
        self._umax = cylinder.max_spool_m

    def reset(self) -> None:
        """No state between cycles."""

    def update(self, t: float, state: State, reference: Reference) -> Command:
        p = self.params
        u = p.gain_m_per_m * (reference.theta1 - state.x1) + p.damping_s * (reference.theta2 - state.x2)
        sent = saturate(u, self._umax)
        spool = (sent,) if self.layout is ValveLayout.FIVE_PORT else (sent, -sent)
        return Command(spool, requested_m=(u,) if self.layout is ValveLayout.FIVE_PORT else (u, -u))
'''

# Step 2: its row in controllers/registry.py (and the import of its module).
IMPORT = "from .toy import Toy, ToyParams\n"
ROW = ('    Law("toy", lambda cylinder, settings, params: Toy(cylinder, ToyParams(**params)), ToyParams,\n'
       '        summary="a proportional toy"),\n')
ROWS_START = "LAWS: dict[str, Law] = {law.key: law for law in (\n"
IMPORTS_END = "from .types import"


def add_toy_law(tree: Path) -> None:
    (tree / "controllers" / "toy.py").write_text(TOY_LAW)
    registry = tree / "controllers" / "registry.py"
    text = registry.read_text()
    assert ROWS_START in text and IMPORTS_END in text, "the recipe's anchors moved: update it and CONTRIBUTING.md"
    text = text.replace(ROWS_START, ROWS_START + ROW, 1)
    text = text.replace(IMPORTS_END, IMPORT + IMPORTS_END, 1)
    registry.write_text(text)


def _digests(tree: Path) -> dict[str, str]:
    return {str(p.relative_to(tree)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(tree.rglob("*")) if p.is_file() and "__pycache__" not in p.parts}


def _rig(tree: Path, *args: str) -> subprocess.CompletedProcess:
    # Run from the copy: python -m puts the working directory first on the path, ahead of the installed tree.
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], cwd=tree, capture_output=True, text=True,
                          timeout=300)


@pytest.fixture(scope="module")
def trees(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    pristine = tmp_path_factory.mktemp("pristine")
    for name in COPIED:
        shutil.copytree(ROOT / name, pristine / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", pristine)
    tree = tmp_path_factory.mktemp("with_toy")
    shutil.copytree(pristine, tree, dirs_exist_ok=True)
    add_toy_law(tree)
    return pristine, tree


@pytest.mark.slow
def test_the_toy_law_touches_two_files(trees: tuple[Path, Path]) -> None:
    pristine, tree = trees
    before, after = _digests(pristine), _digests(tree)
    touched = sorted(name for name in before.keys() | after.keys() if before.get(name) != after.get(name))
    assert touched == ["controllers/registry.py", "controllers/toy.py"]


@pytest.mark.slow
def test_rig_simulate_runs_the_toy_law_with_its_own_parameters(trees: tuple[Path, Path]) -> None:
    _, tree = trees
    runs = {}
    for name, settings in (("defaults", []), ("stiffer", ["--set", "controller.toy.gain_m_per_m=0.05",
                                                          "--set", "controller.toy.damping_s=0.02"])):
        done = _rig(tree, "simulate", "configs/paper.yaml", "--no-log", "--json", "--set", "controller.name=toy",
                    *settings)
        assert done.returncode == 0, done.stderr
        runs[name] = json.loads(done.stdout)
        assert runs[name]["simulated_s"] == pytest.approx(2.0)
    # the parameters reach the law: the stiffer toy tracks the paper's cosine closer
    assert runs["stiffer"]["max_abs_error_m"] < runs["defaults"]["max_abs_error_m"] < 0.05


@pytest.mark.slow
def test_the_toy_parameter_keeps_its_declared_bounds_and_its_key(trees: tuple[Path, Path]) -> None:
    pristine, tree = trees
    done = _rig(tree, "simulate", "configs/paper.yaml", "--no-log", "--set", "controller.name=toy",
                "--set", "controller.toy.gain_m_per_m=2")
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "rig simulate: controller.toy.gain_m_per_m: Input should be less than or equal to 1 (got 2)"]
    done = _rig(tree, "simulate", "configs/paper.yaml", "--no-log", "--set", "controller.gain_m_per_m=0.1")
    assert done.returncode == 2 and "write controller.toy.gain_m_per_m" in done.stderr
    # the untouched copy knows no toy: what ran above was the copy with the recipe applied
    done = _rig(pristine, "simulate", "configs/paper.yaml", "--no-log", "--set", "controller.name=toy")
    assert done.returncode == 2 and "unknown controller 'toy'" in done.stderr


@pytest.mark.slow
def test_the_toy_law_keeps_the_layers(trees: tuple[Path, Path]) -> None:
    _, tree = trees
    done = subprocess.run([str(LINT_IMPORTS), "--no-cache"], cwd=tree, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
