"""A bug of ours: one line naming it, exit 3 (not a trip's 1, not a user error's 2), the traceback in a file."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from rig import cli
from rig.cli import EXIT_INTERNAL_ERROR, main

PAPER = str(Path(__file__).resolve().parents[2] / "configs" / "paper.yaml")


class Boom(RuntimeError):
    pass


@pytest.fixture
def broken_simulate(monkeypatch):
    import rig.simulate

    def explode(*_args, **_kwargs):
        raise Boom("a bug deep inside\nwith a second line")

    monkeypatch.setattr(rig.simulate, "simulate", explode)


def test_internal_error_is_one_line_with_the_traceback_in_a_file(broken_simulate, capsys) -> None:
    code = main(["simulate", PAPER, "--no-log"])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == EXIT_INTERNAL_ERROR and len(lines) == 1, err
    assert lines[0].startswith("rig simulate: internal error: Boom: a bug deep inside with a second line")
    detail = Path(re.search(r"traceback in (\S+)", lines[0]).group(1))
    assert "Traceback" in detail.read_text() and "Boom" in detail.read_text()
    detail.unlink()


def test_debug_prints_the_traceback(broken_simulate, capsys) -> None:
    code = main(["--debug", "simulate", PAPER, "--no-log"])
    err = capsys.readouterr().err
    assert code == EXIT_INTERNAL_ERROR and "Traceback" in err
    Path(re.search(r"traceback in (\S+)", err).group(1)).unlink()


def test_the_exit_codes_differ() -> None:
    assert len({cli.EXIT_OK, cli.EXIT_TRIP, cli.EXIT_USER_ERROR, cli.EXIT_INTERNAL_ERROR}) == 4
