"""A temporary copy of the tree where a recipe of CONTRIBUTING.md is done, and a way to run code in it.

Each recipe test copies the packages, the configs and this folder, makes exactly the edits its
recipe lists (`Copy.edit` fails when the line it adds after is gone: the recipe needs updating),
counts the files it touched, and runs Python in the copy (the copy's packages come first).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("rig", "drivers", "controllers", "plant_emulator", "logs", "pneumatics")


class Copy:
    def __init__(self, destination: Path) -> None:
        self.root = destination
        self.touched: set[str] = set()
        for package in PACKAGES:
            shutil.copytree(ROOT / package, destination / package, ignore=shutil.ignore_patterns("__pycache__"))
        shutil.copytree(ROOT / "configs", destination / "configs")
        (destination / "tests").mkdir()
        shutil.copy(ROOT / "tests" / "__init__.py", destination / "tests")
        shutil.copytree(ROOT / "tests" / "recipes", destination / "tests" / "recipes",
                        ignore=shutil.ignore_patterns("__pycache__", "test_*.py"))

    def write(self, path: str, text: str) -> None:
        """A new file of the recipe."""
        target = self.root / path
        assert not target.exists(), f"{path} exists already"
        target.write_text(text)
        self.touched.add(path)

    def edit(self, path: str, after: str, text: str) -> None:
        """Add text after the (one) line that reads `after`."""
        target = self.root / path
        source = target.read_text()
        assert source.count(after) == 1, f"{path}: the recipe's anchor {after!r} is not there once"
        target.write_text(source.replace(after, after + text))
        self.touched.add(path)

    def python(self, code: str, timeout_s: float = 300) -> str:
        """Run code in the copy; its stdout (the test fails with stderr if it fails)."""
        env = {**os.environ, "PYTHONPATH": str(self.root), "PYTHONDONTWRITEBYTECODE": "1"}
        prelude = ("import rig, sys\n"
                   f"assert rig.__file__.startswith({str(self.root)!r}), rig.__file__  # the copy, not the tree\n")
        done = subprocess.run([sys.executable, "-c", prelude + code], cwd=self.root, env=env,
                              capture_output=True, text=True, timeout=timeout_s)
        assert done.returncode == 0, done.stdout + done.stderr
        return done.stdout
