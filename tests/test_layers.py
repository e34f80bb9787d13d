"""The import layers of DESIGN.md are enforced: `lint-imports` (run by ./test via tools/check) fails
on a copy of the tree where the controllers import the rig, and passes on the same copy untouched."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rig", "drivers", "controllers", "plant_emulator", "logs", "pneumatics")
LINT_IMPORTS = Path(sys.executable).parent / "lint-imports"


def _copy_tree(destination: Path) -> Path:
    shutil.copy(ROOT / "pyproject.toml", destination)
    for package in PACKAGES:
        shutil.copytree(ROOT / package, destination / package, ignore=shutil.ignore_patterns("__pycache__"))
    return destination


def _lint_imports(tree: Path) -> subprocess.CompletedProcess[str]:
    # Run from the copy: import-linter puts the working directory first on the path.
    return subprocess.run([str(LINT_IMPORTS), "--no-cache"], cwd=tree, capture_output=True, text=True, timeout=120)


def test_a_controller_importing_the_rig_breaks_the_layers(tmp_path: Path) -> None:
    tree = _copy_tree(tmp_path)
    clean = _lint_imports(tree)
    assert clean.returncode == 0, clean.stdout + clean.stderr

    with (tree / "controllers" / "types.py").open("a") as module:
        module.write("\nfrom rig import config  # a deliberate layer violation\n")
    broken = _lint_imports(tree)

    assert broken.returncode != 0
    assert "controllers.types -> rig.config" in broken.stdout
    assert "controllers import nothing of ours but their own and pneumatics BROKEN" in broken.stdout
