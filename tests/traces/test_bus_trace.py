"""`rig bus dump` and `rig bus replay` on python-can's virtual bus; the replay's schedule on a fake clock."""

from __future__ import annotations

import io
import itertools
import threading
import time
from pathlib import Path

import can
import pytest

from drivers.protocol import CanProtocol
from logs.can_trace import open_trace_writer, read_trace
from rig.bus_trace import (
    HOLD_AFTER_S,
    ReplaySummary,
    dump,
    master_ids,
    replay,
    replay_frames,
    send_on_schedule,
)
from rig.cli import EXIT_USER_ERROR, main
from rig.config import RigConfig, load_config
from rig.loop import StopRequest

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "emulator-udp.yaml"
_channels = itertools.count()


def virtual(*sets: str) -> tuple[RigConfig, list[str]]:
    overrides = ["can.interface=virtual", f"can.channel=bus-trace-{next(_channels)}-{time.monotonic_ns()}", *sets]
    return load_config(CONFIG, overrides), overrides


def frame(ident: int, data: bytes = b"", t: float = 0.0, **kw) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=ident, data=data, is_extended_id=False, **kw)


class FakeClock:
    """perf_counter and sleep on model time: each sleep overshoots by `overshoot_s`, one sleep stalls."""

    def __init__(self, overshoot_s: float = 3e-4, stall_at: int | None = None, stall_s: float = 0.0) -> None:
        self.now, self.overshoot_s, self.stall_at, self.stall_s, self.sleeps = 100.0, overshoot_s, stall_at, stall_s, 0

    def clock(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps += 1
        self.now += seconds + self.overshoot_s + (self.stall_s if self.sleeps == self.stall_at else 0.0)


def scheduled(frames: list[can.Message], fake: FakeClock, speed: float = 1.0) -> tuple[list[float], ReplaySummary]:
    sent_at: list[float] = []
    summary = ReplaySummary(frames_in_trace=len(frames))
    send_on_schedule(lambda msg: sent_at.append(fake.now), frames, speed, StopRequest(), summary,
                     clock=fake.clock, sleep=fake.sleep)
    return sent_at, summary


def test_replay_keeps_absolute_deadlines_so_oversleeping_never_accumulates() -> None:
    frames = [frame(0x80, t=1000.0 + k * 1e-3) for k in range(1000)]
    sent_at, summary = scheduled(frames, FakeClock(overshoot_s=3e-4))
    assert summary.frames_sent == 1000 and summary.holds == 0
    # sleep(dt) after each frame would end 1000 * 0.3 ms = 0.3 s late; on deadlines each frame is 0.3 ms late
    assert sent_at[-1] - sent_at[0] == pytest.approx(0.999, abs=1e-9)
    assert max(summary.lateness_s) == pytest.approx(3e-4, abs=1e-9)


def test_replay_scales_the_spacing_by_speed() -> None:
    frames = [frame(0x80, t=k * 4e-3) for k in range(101)]
    sent_at, _ = scheduled(frames, FakeClock(overshoot_s=0.0), speed=2.0)
    assert sent_at[-1] - sent_at[0] == pytest.approx(0.2, abs=1e-9)


def test_after_a_stall_the_replay_holds_instead_of_bursting() -> None:
    frames = [frame(0x80, t=k * 1e-3) for k in range(100)]
    sent_at, summary = scheduled(frames, FakeClock(overshoot_s=0.0, stall_at=30, stall_s=0.025))
    assert summary.holds == 1 and summary.held_s == pytest.approx(0.025, abs=1e-9)
    gaps = [b - a for a, b in itertools.pairwise(sent_at)]
    assert min(gaps[30:]) == pytest.approx(1e-3, abs=1e-9)        # the recorded spacing, no catch-up
    assert sent_at[-1] - sent_at[0] == pytest.approx(0.099 + 0.025, abs=1e-9)
    assert 0.025 > HOLD_AFTER_S


def test_only_master_keeps_the_rigs_ids_and_no_error_frames() -> None:
    protocol = CanProtocol()
    from controllers.types import ValveLayout

    ids = master_ids(protocol, ValveLayout.FIVE_PORT)
    assert {0x000, 0x080, 0x230, 0x701, 0x610}.issubset(ids) and not {0x190, 0x710, 0x590} & ids
    trace = [frame(0x000, b"\x01\x00"), frame(0x080, b"\x01"), frame(0x190, bytes(5)), frame(0x230, bytes(4)),
             frame(0x710, b"\x05"), can.Message(is_error_frame=True), frame(0x701, b"\x05")]
    assert [m.arbitration_id for m in replay_frames(trace, ids)] == [0x000, 0x080, 0x230, 0x701]
    assert len(replay_frames(trace, None)) == 6


def test_dump_captures_every_frame_names_ids_and_counts_wrong_lengths(tmp_path: Path) -> None:
    config, _ = virtual()
    sender, listener = can.Bus(**config.can.bus_kwargs()), can.Bus(**config.can.bus_kwargs())
    sent = [frame(0x080, b"\x01"), frame(0x190, bytes(5)), frame(0x190, bytes(3)), frame(0x5A5, b"\xAA"),
            frame(0x1A0, bytes(7)), can.Message(arbitration_id=0x190, is_remote_frame=True, dlc=5,
                                                is_extended_id=False),
            can.Message(arbitration_id=0x1ABCDE, data=b"\x01", is_extended_id=True)] * 3

    said = io.StringIO()

    def send_all() -> None:
        deadline = time.monotonic() + 30
        while "capturing" not in said.getvalue() and time.monotonic() < deadline:   # its bus is open
            time.sleep(0.01)
        for msg in sent:
            sender.send(msg)

    thread = threading.Thread(target=send_all)
    thread.start()
    out = tmp_path / "dump.log"
    try:
        summary = dump(config, out, duration_s=1.5, out=said)
    finally:
        thread.join()
    heard = []
    while (msg := listener.recv(0.05)) is not None:
        heard.append(msg)
    sender.shutdown()
    listener.shutdown()
    assert len(heard) == len(sent)          # the listener hears the sender alone: dump sent nothing
    back = list(read_trace(out))
    assert [(m.arbitration_id, bytes(m.data), m.is_remote_frame) for m in back] == \
           [(m.arbitration_id, bytes(m.data), m.is_remote_frame) for m in sent]
    rows = {(r["kind"], r["id"]): r for r in summary.rows()}
    assert rows[("std", 0x190)]["name"] == "Encoder_Position" and rows[("std", 0x190)]["frames"] == 6
    assert rows[("std", 0x190)]["wrong_length"] == 3 and rows[("std", 0x190)]["expected_length"] == 5
    assert rows[("std", 0x080)]["name"] == "SYNC" and rows[("std", 0x1A0)]["wrong_length"] == 0
    assert rows[("std", 0x5A5)]["name"] == "" and rows[("remote", 0x190)]["frames"] == 3
    assert rows[("ext", 0x1ABCDE)]["frames"] == 3 and summary.frames == len(sent)
    table = summary.table()
    assert "Encoder_Position" in table and "3 (DBC: 5)" in table and "of a length the DBC does not give" in table


def test_replay_sends_the_trace_in_order_and_ends_with_the_valves_safe(tmp_path: Path) -> None:
    config, _ = virtual()
    trace = tmp_path / "trace.blf"
    frames = [frame(0x000, b"\x01\x00", 10.0), frame(0x080, b"\x01", 10.001), frame(0x190, bytes(5), 10.0012),
              frame(0x230, b"\x01\x00\x10\x00", 10.0015), frame(0x080, b"\x02", 10.002),
              frame(0x701, b"\x05", 10.003)]
    writer = open_trace_writer(trace)
    for msg in frames:
        writer.on_message_received(msg)
    writer.stop()
    listener = can.Bus(**config.can.bus_kwargs())
    summary = replay(config, trace, only_master=True, out=io.StringIO())
    heard = []
    while (msg := listener.recv(0.05)) is not None:
        heard.append(msg)
    listener.shutdown()
    assert summary.frames_sent == 5 and summary.frames_skipped == 1 and summary.safe_sent
    assert [(m.arbitration_id, bytes(m.data)) for m in heard[:5]] == \
           [(m.arbitration_id, bytes(m.data)) for m in frames if m.arbitration_id != 0x190]
    assert heard[5].arbitration_id == 0x230 and heard[5].data[0] & 1 == 0     # setpoint 0, disabled
    assert "sent 5 of 6 frames" in summary.line() and "safe command" in summary.line()


def test_bus_commands_refuse_bad_input_in_one_line(tmp_path: Path, capsys) -> None:
    _, sets = virtual()
    args = [a for s in sets for a in ("--set", s)]
    cases = [
        (["bus", "dump", str(CONFIG), str(tmp_path / "x.pcap"), *args], "unknown trace format '.pcap'"),
        (["bus", "dump", str(CONFIG), str(tmp_path / "x.log"), "--duration", "-1", *args], "--duration"),
        (["bus", "replay", str(tmp_path / "none.log"), str(CONFIG), *args], "no such trace file"),
        (["bus", "replay", str(tmp_path / "x.txt"), str(CONFIG), *args], "unknown trace format"),
    ]
    trace = tmp_path / "ok.log"
    writer = open_trace_writer(trace)
    writer.on_message_received(frame(0x080, b"\x01", 1.0))
    writer.stop()
    cases.append((["bus", "replay", str(trace), str(CONFIG), "--speed", "0", *args], "--speed"))
    for argv, words in cases:
        assert main(argv) == EXIT_USER_ERROR, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, (argv, err)


def test_dump_to_an_unwritable_place_is_one_line(tmp_path: Path, capsys) -> None:
    _, sets = virtual()
    args = [a for s in sets for a in ("--set", s)]
    assert main(["bus", "dump", str(CONFIG), str(tmp_path / "no-dir" / "x.blf"), "--duration", "0.1", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot write" in err
