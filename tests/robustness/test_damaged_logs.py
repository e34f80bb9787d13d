"""Damaged logs through rig report, review and recover: every intact cycle comes back, the damage is named.

Classes: truncated, a chunk overwritten (inside and across its header), empty,
not MCAP, a directory. The log is synthetic with small chunks, so the damage
sits with intact chunks on both sides.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from logs.reader import read_run
from logs.writer import InProcessLogWriter
from rig.cli import EXIT_OK, EXIT_USER_ERROR, main
from tests.logs.conftest import write_synthetic_log

N_CYCLES = 3000


@pytest.fixture(scope="module")
def intact(tmp_path_factory) -> tuple[Path, list]:
    path = tmp_path_factory.mktemp("logs") / "intact.mcap"
    write_synthetic_log(InProcessLogWriter, path, n=N_CYCLES)
    with open(path, "rb") as stream:
        chunks = sorted(make_reader(stream).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 10
    return path, chunks


def _noise(n: int, seed: int = 14) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


def _damaged(intact, tmp_path: Path, kind: str) -> tuple[Path, int | None]:
    """A damaged copy and the 1-based number of the chunk hit (None for a cut)."""
    source, chunks = intact
    data = bytearray(source.read_bytes())
    middle = len(chunks) // 2
    at = chunks[middle].chunk_start_offset
    if kind == "truncated":
        data = data[: at + 100]
        middle = None
    elif kind == "chunk overwritten":
        data[at + 200 : at + 456] = _noise(256)
        middle += 1
    elif kind == "chunk header overwritten":
        data[at : at + 40] = _noise(40)
        middle += 1
    elif kind == "overwritten, no summary":
        data[at + 200 : at + 456] = _noise(256)
        data = data[: chunks[-1].chunk_start_offset + chunks[-1].chunk_length]
        middle += 1
    path = tmp_path / f"{kind.replace(' ', '-').replace(',', '')}.mcap"
    path.write_bytes(bytes(data))
    return path, middle


READABLE = ["truncated", "chunk overwritten", "chunk header overwritten", "overwritten, no summary"]


def _one_damage_line(err: str, command: str) -> str:
    lines = [line for line in err.splitlines() if line.startswith(f"rig {command}: log damaged")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("kind", READABLE)
def test_report_reads_every_intact_chunk_and_names_the_damage(intact, tmp_path, capsys, kind) -> None:
    path, chunk = _damaged(intact, tmp_path, kind)
    assert main(["report", str(path), "--json"]) == EXIT_OK
    out, err = capsys.readouterr()
    figures = json.loads(out)
    line = _one_damage_line(err, "report")
    run = read_run(path)
    cycles = run.cycles["cycle"]
    assert np.all(np.diff(cycles) > 0) and np.all((cycles >= 0) & (cycles < N_CYCLES)), "garbage read as data"
    (damage,) = [d for d in figures["log_damage"] if d["chunk"] is not None] or figures["log_damage"]
    assert damage["offset"] > 0 and f"byte {damage['offset']}" in line
    if kind == "truncated":
        assert figures["log_complete"] is False and run.n_cycles < N_CYCLES
        return
    # After the damage: the cycles of every later chunk are there, only the damaged chunk's are missing.
    assert cycles[-1] == N_CYCLES - 1
    assert damage["chunk"] == chunk and f"chunk {chunk}" in line
    assert damage["cycles_lost"] == N_CYCLES - run.n_cycles > 0
    assert f"{damage['cycles_lost']} cycles lost" in line


@pytest.mark.parametrize("kind", READABLE)
def test_recover_keeps_every_intact_chunk(intact, tmp_path, capsys, kind) -> None:
    path, _ = _damaged(intact, tmp_path, kind)
    out_path = tmp_path / "recovered.mcap"
    assert main(["recover", str(path), str(out_path)]) == EXIT_OK
    _, err = capsys.readouterr()
    _one_damage_line(err, "recover")
    before, after = read_run(path), read_run(out_path)
    assert after.complete and not after.damage
    np.testing.assert_array_equal(after.cycles["cycle"], before.cycles["cycle"])
    np.testing.assert_array_equal(after.cycles["position_m"], before.cycles["position_m"])


@pytest.mark.parametrize("kind", READABLE[:2])
def test_review_converts_what_is_intact(intact, tmp_path, capsys, kind) -> None:
    path, _ = _damaged(intact, tmp_path, kind)
    rrd = tmp_path / "out.rrd"
    assert main(["review", str(path), "--save", str(rrd)]) == EXIT_OK
    _, err = capsys.readouterr()
    _one_damage_line(err, "review")
    assert rrd.stat().st_size > 0


def _unreadable(tmp_path: Path, kind: str) -> Path:
    path = tmp_path / f"{kind}.mcap"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "not-mcap":
        path.write_bytes(_noise(5000))
    elif kind == "text":
        path.write_text("plant:\n  mass_kg: 3\n")
    elif kind == "magic-only":
        path.write_bytes(b"\x89MCAP0\r\n")
    elif kind == "directory":
        path.mkdir()
    return path


@pytest.mark.parametrize("kind", ["empty", "not-mcap", "text", "magic-only", "directory", "missing"])
@pytest.mark.parametrize("command", ["report", "review", "recover"])
def test_unreadable_logs_are_one_line_exit_2(tmp_path, capsys, kind, command) -> None:
    path = _unreadable(tmp_path, kind)
    argv = {"report": ["report", str(path)], "review": ["review", str(path), "--save", str(tmp_path / "x.rrd")],
            "recover": ["recover", str(path), str(tmp_path / "out.mcap")]}[command]
    assert main(argv) == EXIT_USER_ERROR
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"rig {command}: {path}"), err
    assert "Traceback" not in err and not out
