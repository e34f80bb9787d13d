"""The bulk trace writers write what python-can's own writers write, frame by frame, byte for byte.

`rig export` formats text lines per block of frames (logs/trace_text.py) and builds BLF's
objects and containers with numpy (logs/trace_blf.py); here each format's file is written both
ways to the same path (TRC's header names it) and compared: identical bytes, but for ASC's
first line, the date the file was written. Two sets of frames: a real run's, and made-up ones
with every kind the log can hold (extended ids, error, remote and remote-extended frames, 0 to
8 data bytes, both directions, equal timestamps, a span beyond 1000 s that widens ASC's and
TRC's time columns); each also cut in blocks of 7 frames, so block seams are crossed often.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import logs.can_trace as can_trace
from logs.can_trace import export_frames, read_trace
from logs.reader import Frames
from logs.schema import FLAG_ERROR, FLAG_EXTENDED, FLAG_REMOTE, FLAG_RX

SUFFIXES = [".asc", ".blf", ".log", ".trc", ".csv"]


def every_kind_of_frame(n: int = 3000, seed: int = 1) -> Frames:
    rng = np.random.default_rng(seed)
    flags = rng.choice([0, FLAG_RX, FLAG_EXTENDED, FLAG_EXTENDED | FLAG_RX, FLAG_REMOTE | FLAG_RX,
                        FLAG_REMOTE | FLAG_EXTENDED, FLAG_ERROR | FLAG_RX, FLAG_ERROR | FLAG_EXTENDED], size=n)
    ids = np.where(flags & FLAG_EXTENDED, rng.integers(0, 2**29, size=n), rng.integers(0, 0x800, size=n))
    dlc = np.where(flags & FLAG_REMOTE, 0, rng.integers(0, 9, size=n)).astype(np.uint8)
    steps = rng.exponential(1e-3, size=n) * (rng.random(n) > 0.05)   # some frames share a timestamp
    steps[n // 2] = 1500.0                                            # ASC: over 1000 s after its start
    stamps = 1.797e9 + rng.random() + np.cumsum(steps)
    offset = np.zeros(n, dtype=np.int64)
    offset[1:] = np.cumsum(dlc.astype(np.int64))[:-1]
    return Frames(cycle=np.arange(n), timestamp_s=stamps, arbitration_id=ids.astype(np.uint32),
                  flags=flags.astype(np.uint8), dlc=dlc, offset=offset,
                  data=rng.integers(0, 256, size=int(dlc.sum()), dtype=np.uint8), cycle_t_s=stamps - stamps[0])


def _written(path: Path, suffix: str) -> bytes:
    data = path.read_bytes()
    return data.split(b"\n", 1)[1] if suffix == ".asc" else data   # ASC's first line: the date of writing


def _refuse(*args: object) -> None:
    raise AssertionError("the bulk writer fell back to one message at a time")


@pytest.fixture(params=["run", "every kind"])
def some_frames(request, frames: Frames) -> Frames:
    return frames if request.param == "run" else every_kind_of_frame()


@pytest.mark.parametrize("block", [can_trace.BLOCK_FRAMES, 7])
@pytest.mark.parametrize("suffix", SUFFIXES)
def test_bulk_export_is_byte_for_byte_python_cans_writer(some_frames: Frames, tmp_path: Path, monkeypatch,
                                                         suffix: str, block: int) -> None:
    out = tmp_path / f"trace{suffix}"
    with monkeypatch.context() as python_can_only:
        python_can_only.setattr(can_trace, "write_frames", can_trace.write_each)
        reference = export_frames(some_frames, out)
    expected = _written(out, suffix)
    monkeypatch.setattr(can_trace, "BLOCK_FRAMES", block)
    monkeypatch.setattr(can_trace, "write_each", _refuse)
    result = export_frames(some_frames, out)
    assert result == reference and result.frames > 1000
    assert _written(out, suffix) == expected
    assert len(list(read_trace(out))) == result.frames


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_from_and_to_in_bulk_select_what_python_can_is_given(tmp_path: Path, monkeypatch, suffix: str) -> None:
    frames, out = every_kind_of_frame(), tmp_path / f"part{suffix}"
    with monkeypatch.context() as python_can_only:
        python_can_only.setattr(can_trace, "write_frames", can_trace.write_each)
        reference = export_frames(frames, out, t_from=0.5, t_to=1.0)
    expected = _written(out, suffix)
    assert export_frames(frames, out, t_from=0.5, t_to=1.0) == reference
    assert _written(out, suffix) == expected and 0 < reference.frames < len(frames) // 2


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_an_empty_selection_writes_python_cans_empty_trace(tmp_path: Path, suffix: str) -> None:
    frames, out = every_kind_of_frame(), tmp_path / f"none{suffix}"
    result = export_frames(frames, out, t_from=1e6)
    assert result.frames == 0 and list(read_trace(out)) == []
