"""`rig export LOG --can OUT`: every frame of a logged run, read back with python-can's readers.

The run is real (rig.run.run against the emulator's node, lockstep, on python-can's virtual bus):
bring-up (NMT, SDO), arming, SYNCs, setpoints, heartbeats, TPDOs and a remote frame. Error
frames and extended ids come from the synthetic log of the log tests.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cantools
import numpy as np
import pytest

from drivers.protocol import DEFAULT_DBC
from logs.can_trace import export_can, read_trace
from logs.reader import Frames, read_run
from logs.schema import FLAG_ERROR, FLAG_EXTENDED, FLAG_REMOTE, FLAG_RX
from logs.writer import InProcessLogWriter
from rig.cli import EXIT_OK, EXIT_USER_ERROR, main
from tests.logs.conftest import write_synthetic_log

HAS_ASAMMDF = importlib.util.find_spec("asammdf") is not None
# (suffix, timestamps compared absolute or relative to the first frame, tolerance s, keeps direction)
# ASC's header dates its start to the millisecond, TRC's start time is days since 1899 in a double
# (~1 us): their frames' offsets from the first are the 1 us figures.
FORMATS = [
    (".asc", "relative", 1e-6, True),
    (".blf", "absolute", 1e-6, True),
    (".log", "absolute", 1e-6, True),
    (".trc", "relative", 1e-6, True),
    (".csv", "absolute", 1e-6, False),      # python-can's CSV has no direction column
    pytest.param(".mf4", "absolute", 1e-6, True,
                 marks=pytest.mark.skipif(not HAS_ASAMMDF, reason="MF4 needs asammdf (the mf4 extra)")),
]


def _in_time_order(frames: Frames) -> np.ndarray:
    return np.argsort(frames.timestamp_s, kind="stable")


def _payload(frames: Frames, i: int) -> bytes:
    start = int(frames.offset[i])
    return frames.data[start : start + int(frames.dlc[i])].tobytes()


def test_the_run_log_holds_bring_up_arming_and_a_remote_frame(frames: Frames) -> None:
    ids = set(frames.arbitration_id.tolist())
    assert {0x000, 0x080, 0x190, 0x230, 0x701, 0x710}.issubset(ids)          # NMT, SYNC, TPDO, RPDO, heartbeats
    assert any(0x600 <= i < 0x680 for i in ids) and any(0x580 <= i < 0x600 for i in ids)   # SDO both ways
    assert np.count_nonzero(frames.flags & FLAG_REMOTE) >= 1


@pytest.mark.parametrize(("suffix", "timing", "tolerance_s", "direction"), FORMATS)
def test_every_frame_reads_back_with_id_data_direction_and_time(run_log: Path, frames: Frames, tmp_path: Path,
                                                                suffix: str, timing: str, tolerance_s: float,
                                                                direction: bool) -> None:
    out = tmp_path / f"run{suffix}"
    result = export_can(run_log, out)
    back = list(read_trace(out))
    order = _in_time_order(frames)
    if suffix == ".trc":   # python-can's TRC writer has no remote (or error) frames: counted, left out
        kept = (frames.flags[order] & (FLAG_REMOTE | FLAG_ERROR)) == 0
        assert result.left_out == np.count_nonzero(~kept) >= 1
        order = order[kept]
    assert result.frames == len(back) == len(order) > 1500
    assert [m.arbitration_id for m in back] == frames.arbitration_id[order].tolist()
    assert [bytes(m.data) if not m.is_remote_frame else b"" for m in back] == [_payload(frames, i) for i in order]
    assert [m.is_remote_frame for m in back] == ((frames.flags[order] & FLAG_REMOTE) != 0).tolist()
    if direction:
        assert [m.is_rx for m in back] == ((frames.flags[order] & FLAG_RX) != 0).tolist()
        assert sum(not m.is_rx for m in back) > 700      # SYNCs and setpoints: sent by the rig
    stamps = np.array([m.timestamp for m in back])
    logged = frames.timestamp_s[order]
    if suffix == ".trc":   # its start time: days since 1899 in a double
        assert abs(stamps[0] - logged[0]) <= 5e-6
    if timing == "relative":
        stamps, logged = stamps - stamps[0], logged - logged[0]
    assert np.max(np.abs(stamps - logged)) <= tolerance_s


def test_cantools_decodes_the_same_signals_from_the_export_as_from_the_log(run_log: Path, frames: Frames,
                                                                          tmp_path: Path) -> None:
    database = cantools.database.load_file(str(DEFAULT_DBC))
    known = {m.frame_id for m in database.messages}

    def decoded(pairs):
        return [(ident, database.decode_message(ident, data)) for ident, data in pairs if ident in known]

    order = _in_time_order(frames)
    from_log = decoded((int(frames.arbitration_id[i]), _payload(frames, i)) for i in order
                       if not frames.flags[i] & (FLAG_REMOTE | FLAG_ERROR))
    assert len({ident for ident, _ in from_log}) >= 6 and len(from_log) > 1500
    for suffix in (".blf", ".log", ".asc", ".trc"):
        out = tmp_path / f"run{suffix}"
        export_can(run_log, out)
        from_trace = decoded((m.arbitration_id, bytes(m.data)) for m in read_trace(out) if not m.is_remote_frame)
        assert from_trace == from_log, suffix


def test_from_and_to_select_the_cycles_of_that_run_time(run_log: Path, frames: Frames, tmp_path: Path) -> None:
    out = tmp_path / "part.log"
    result = export_can(run_log, out, t_from=0.1, t_to=0.2)
    back = list(read_trace(out))
    expected = (frames.cycle_t_s >= 0.1) & (frames.cycle_t_s <= 0.2)
    assert result.frames == len(back) == int(np.count_nonzero(expected)) > 300
    assert min(m.timestamp for m in back) >= frames.timestamp_s[expected].min() - 1e-6


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log", ".csv", pytest.param(
    ".mf4", marks=pytest.mark.skipif(not HAS_ASAMMDF, reason="MF4 needs asammdf (the mf4 extra)"))])
def test_error_frames_and_extended_ids_stay_what_they_are(tmp_path: Path, suffix: str) -> None:
    log = tmp_path / "synthetic.mcap"
    write_synthetic_log(InProcessLogWriter, log, n=200)
    frames = read_run(log).frames
    out = tmp_path / f"synthetic{suffix}"
    export_can(log, out)
    back = list(read_trace(out))
    order = _in_time_order(frames)
    assert len(back) == len(order)
    errors = (frames.flags[order] & FLAG_ERROR) != 0
    assert [m.is_error_frame for m in back] == errors.tolist() and errors.sum() > 10
    data_frames = [(m, i) for m, i, e in zip(back, order, errors, strict=True) if not e]
    assert all(m.is_extended_id == bool(frames.flags[i] & FLAG_EXTENDED) for m, i in data_frames)
    assert all(m.arbitration_id == frames.arbitration_id[i] for m, i in data_frames)


def test_rig_export_prints_what_it_wrote_and_refuses_a_bad_format(run_log: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "run.blf"
    assert main(["export", str(run_log), "--can", str(out)]) == EXIT_OK
    assert f"to {out}" in capsys.readouterr().out
    assert main(["export", str(run_log), "--can", str(tmp_path / "run.pcap")]) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown trace format '.pcap'" in err
    assert main(["export", str(run_log), "--can", str(tmp_path / "no-dir" / "run.log")]) == EXIT_USER_ERROR
    assert "cannot write" in capsys.readouterr().err
    assert main(["export", str(run_log), "--can", str(out), "--from", "0.3", "--to", "0.1"]) == EXIT_USER_ERROR
    assert "before --from" in capsys.readouterr().err


def test_a_damaged_log_exports_every_intact_chunk_and_says_what_was_lost(tmp_path: Path, capsys) -> None:
    log, cut = tmp_path / "synthetic.mcap", tmp_path / "cut.mcap"
    write_synthetic_log(InProcessLogWriter, log, n=3000)   # small chunks: the cut leaves many intact
    data = log.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    intact = read_run(cut)
    assert intact.read_error and 1000 < len(intact.frames) < len(read_run(log).frames)
    out = tmp_path / "cut.log"
    assert main(["export", str(cut), "--can", str(out)]) == EXIT_OK
    captured = capsys.readouterr()
    assert f"wrote {len(intact.frames)} frames" in captured.out
    assert captured.err.startswith("rig export: ") and intact.read_error in captured.err
    assert len(list(read_trace(out))) == len(intact.frames)


def test_a_log_without_frames_is_one_line(tmp_path: Path, capsys) -> None:
    log = tmp_path / "sim.mcap"
    assert main(["simulate", "configs/paper.yaml", "--set", "trajectory.duration_s=0.05", "--log", str(log)]) == 0
    capsys.readouterr()
    assert main(["export", str(log), "--can", str(tmp_path / "sim.asc")]) == EXIT_USER_ERROR
    assert "holds no CAN frames" in capsys.readouterr().err


@pytest.mark.skipif(HAS_ASAMMDF, reason="asammdf is installed: MF4 is written")
def test_mf4_without_asammdf_is_one_line_saying_what_to_install(tmp_path) -> None:
    from logs.can_trace import TraceError, open_trace_writer

    with pytest.raises(TraceError) as refused:
        open_trace_writer(tmp_path / "run.mf4")
    message = str(refused.value)
    said = message.split(": ", 1)[1]   # after the path (which holds this test's name)
    assert said.count("asammdf") == 1 and "pip install 'pneumatic-hil-rig[mf4]'" in said, message
