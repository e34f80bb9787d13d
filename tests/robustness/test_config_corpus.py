"""Hostile configs, --set values and arguments: each ends with exit 2 and one line naming the key, never a traceback.

The corpus (tests/robustness/corpus.py) is generated mostly from the config's own
fields. Cases run in-process through rig.cli.main (fast); a sample runs through
the real `rig` command too.
"""

from __future__ import annotations

import collections
import subprocess
import sys
from pathlib import Path

import pytest

from rig.cli import EXIT_USER_ERROR, main
from tests.robustness.corpus import BASES, ROOT, TMP, Case, all_cases, write_files

CASES = all_cases()


@pytest.fixture(scope="module")
def corpus_dir(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("corpus")
    write_files(tmp)
    return tmp


def argv_of(case: Case, tmp: Path) -> list[str]:
    config = (case.config or str(BASES[case.base])).replace(TMP, str(tmp))
    sets = [s.replace(TMP, str(tmp)) for s in case.sets]
    if case.command in ("run", "emulate"):
        # Never a udp_multicast bus in the default namespace, even if a case were wrongly accepted.
        config = case.config.replace(TMP, str(tmp)) if case.config else str(BASES[0])
        sets = ["can.interface=virtual", *sets]
    argv = [case.command, config, *[a for s in sets for a in ("--set", s)], *case.extra]
    if case.command == "simulate" and not any(s.startswith("logging.") for s in case.sets):
        argv.append("--no-log")
    elif case.command == "simulate":
        argv += ["--json"]
    return argv


def test_the_corpus_is_large_and_covers_every_class() -> None:
    classes = collections.Counter(case.klass for case in CASES)
    assert len(CASES) >= 150
    for klass in ("inf/nan", "boolean for a number", "non-boolean for a flag", "wrong enum string",
                  "physically impossible", "safety switched off by a value", "tiny/huge period or rate",
                  "node-id collision", "unreadable or hostile file", "unusable can.channel",
                  "logging.directory a file", "logging.name not a plain name", "--duration", "bad --set"):
        assert classes[klass] > 0, klass
    assert len({case.id for case in CASES}) == len(CASES), "case ids must be unique"


@pytest.mark.parametrize("case", CASES, ids=[case.id[:80] for case in CASES])
def test_rejected_in_one_line_naming_the_key(case: Case, corpus_dir: Path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(corpus_dir)         # a wrongly accepted case writes nothing into the repository
    code = main(argv_of(case, corpus_dir))
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err, err
    assert code == EXIT_USER_ERROR, f"exit {code}: {err}"
    assert len(lines) == 1, err
    assert case.names in lines[0], lines[0]
    assert not case.not_said or case.not_said not in lines[0], lines[0]
    assert lines[0].startswith(f"rig {case.command}: "), lines[0]


SAMPLE_THROUGH_THE_COMMAND = [
    "plant.mass_kg=.nan", "plant.mass_kg=true", "issue: nan limits + inf error + 0.9 m amplitude",
    "file alias-bomb.yaml", "file zero", "file random-0.yaml", "file duplicate-sections.yaml", "file empty.yaml",
    "run --duration 'nan'", "emulate --duration '-1'", "logging.directory is a file", "loop.period_s=1e-9",
]


@pytest.mark.parametrize("case_id", SAMPLE_THROUGH_THE_COMMAND)
def test_the_real_command_agrees(case_id: str, corpus_dir: Path) -> None:
    case = next(c for c in CASES if c.id == case_id)
    done = subprocess.run([sys.executable, "-m", "rig.cli", *argv_of(case, corpus_dir)], capture_output=True,
                          text=True, cwd=ROOT, timeout=120)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert "Traceback" not in done.stderr
    assert done.returncode == EXIT_USER_ERROR, done.stderr
    assert len(lines) == 1 and case.names in lines[0], done.stderr
