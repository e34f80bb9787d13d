"""Nothing written is lost: SIGKILL of the rig, SIGINT to its group, a killed writer, a full disk."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from logs.mcap_scan import LogError
from logs.reader import read_run
from logs.recover import recover
from logs.writer import InProcessLogWriter, LogWriter
from tests.logs.synthetic import make_frames, make_record

ROOT = Path(__file__).resolve().parents[2]


def _start_stub(path: Path) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.logs.rig_stub", str(path)],
        cwd=ROOT, stdout=subprocess.PIPE, text=True, start_new_session=True,
    )
    line = proc.stdout.readline()
    assert line.startswith("ready"), f"stub did not start: {line!r}"
    return proc, int(line.split()[1])


def _wait_gone(pid: int, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        # a zombie still answers kill(0); it is finished once its state is Z
        try:
            if Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z":
                return
        except FileNotFoundError:
            return
        time.sleep(0.05)
    raise AssertionError(f"process {pid} still running after {timeout_s} s")


def _wait_for_a_chunk(path: Path, timeout_s: float = 30.0) -> None:
    """Until the file being written holds a readable cycle (a hang guard, no wall-clock claim)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if read_run(path).n_cycles > 0:
                return
        except (LogError, OSError):
            pass
        assert time.monotonic() < deadline, f"{path}: no cycle readable after {timeout_s:g} s"
        time.sleep(0.02)


def _assert_cycles_consecutive(run) -> None:
    assert run.n_cycles > 300
    np.testing.assert_array_equal(run.cycles["cycle"], np.arange(run.n_cycles))


def test_sigkill_of_the_rig_leaves_a_finished_file(tmp_path):
    path = tmp_path / "killed.mcap"
    proc, writer_pid = _start_stub(path)
    time.sleep(0.3)
    proc.kill()
    proc.wait()
    _wait_gone(writer_pid)  # the writer saw EOF and finalized the file
    run = read_run(path)
    assert run.complete
    _assert_cycles_consecutive(run)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_to_the_process_group_does_not_lose_the_file(tmp_path, signum):
    path = tmp_path / "interrupted.mcap"
    proc, writer_pid = _start_stub(path)
    time.sleep(0.3)
    os.killpg(proc.pid, signum)  # reaches the rig; the writer has its own process group (a Ctrl-C during its start-up cannot kill it)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    assert "closed None" in out
    run = read_run(path)
    assert run.complete
    _assert_cycles_consecutive(run)


def test_killed_writer_is_reported_and_the_file_recovers(tmp_path):
    path = tmp_path / "writer_killed.mcap"
    rng = np.random.default_rng(0)
    writer = LogWriter.open(path, "a: 1\n", {}, "v", {}, chunk_size=8 * 1024, flush_interval_s=0.1)
    written = 0
    for i in range(400):
        writer.write_cycle(make_record(i, rng), make_frames(i, rng))
        written += 1
        time.sleep(0.0005)
    _wait_for_a_chunk(path)  # the writer has closed a chunk (a loaded machine gets there later)
    os.kill(writer.pid, signal.SIGKILL)
    _wait_gone(writer.pid)
    deadline = time.monotonic() + 10
    i = written
    while writer.failed is None and time.monotonic() < deadline:
        writer.write_cycle(make_record(i, rng))
        i += 1
        time.sleep(0.001)
    assert writer.failed is not None and "died" in writer.failed
    writer.close()

    truncated = read_run(path)
    assert not truncated.complete
    assert 0 < truncated.n_cycles <= written
    np.testing.assert_array_equal(truncated.cycles["cycle"], np.arange(truncated.n_cycles))

    fixed = tmp_path / "recovered.mcap"
    result = recover(path, fixed)
    assert result.messages > 0 and not result.complete_source
    run = read_run(fixed)
    assert run.complete
    assert run.n_cycles == truncated.n_cycles
    assert run.config_yaml == "a: 1\n"
    for name, column in truncated.cycles.items():
        np.testing.assert_array_equal(run.cycles[name], column, err_msg=name)


def test_recover_of_a_cut_file(tmp_path, writer_class=InProcessLogWriter):
    """Cutting a finished file anywhere leaves a prefix of its cycles."""
    from tests.logs.conftest import write_synthetic_log

    path = tmp_path / "full.mcap"
    write_synthetic_log(InProcessLogWriter, path, n=3000)
    full = read_run(path)
    data = path.read_bytes()
    for fraction in (0.3, 0.7):
        cut = tmp_path / f"cut{fraction}.mcap"
        cut.write_bytes(data[: int(len(data) * fraction)])
        recover(cut, tmp_path / "out.mcap")
        run = read_run(tmp_path / "out.mcap")
        assert 0 < run.n_cycles < full.n_cycles
        for name in ("cycle", "position_m", "breakaway"):
            np.testing.assert_array_equal(run.cycles[name], full.cycles[name][: run.n_cycles])


def test_recover_refuses_nonsense(tmp_path):
    with pytest.raises(ValueError, match="no such log file"):
        recover(tmp_path / "none.mcap", tmp_path / "out.mcap")
    (tmp_path / "same.mcap").write_bytes(b"x")
    with pytest.raises(ValueError, match="other than the source"):
        recover(tmp_path / "same.mcap", tmp_path / "same.mcap")


@pytest.fixture
def tiny_disk(tmp_path):
    mount = tmp_path / "tiny"
    mount.mkdir()
    result = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mount)], capture_output=True)
    if result.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs (needs root): {result.stderr.decode().strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


@pytest.mark.parametrize("writer_class", [LogWriter, InProcessLogWriter], ids=["process", "in_process"])
def test_full_disk_sets_failed_and_keeps_earlier_data(tiny_disk, writer_class):
    path = tiny_disk / "full.mcap"
    rng = np.random.default_rng(0)
    writer = writer_class.open(path, "a: 1\n", {}, "v", {}, chunk_size=8 * 1024, flush_interval_s=0.05)
    deadline = time.monotonic() + 20
    i = 0
    while writer.failed is None and time.monotonic() < deadline:
        writer.write_cycle(make_record(i, rng), make_frames(i, rng))
        i += 1
        if i % 50 == 0:
            time.sleep(0.002)
    assert writer.failed is not None, "the disk never filled"
    assert "disk full" in writer.failed
    writer.close()
    writer.close()
    assert "disk full" in (writer.failed or "")
    run = read_run(path)
    # Every cycle the disk took stays readable, in order. It may be all of them: the write that failed
    # can be one of the other records (frames, the index), and the writer process reports it a little
    # after the cycles already written were flushed.
    assert 0 < run.n_cycles <= i
    np.testing.assert_array_equal(run.cycles["cycle"], np.arange(run.n_cycles))


@pytest.mark.skipif(not hasattr(os, "SCHED_FIFO"), reason="no SCHED_FIFO on this platform")
def test_writer_process_gives_up_inherited_real_time_priority(tmp_path):
    """Started by a SCHED_FIFO loop pinned to a CPU, the writer must not compete with it at that priority."""
    script = (
        "import os, sys, time\n"
        "try:\n"
        "    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))\n"
        "    os.sched_setaffinity(0, {0})\n"
        "except OSError as exc:\n"
        "    print('refused', exc); sys.exit(0)\n"
        "from logs.writer import LogWriter\n"
        f"writer = LogWriter.open({str(tmp_path / 'rt.mcap')!r}, 'a: 1\\n', {{}}, 'rt', {{}})\n"
        "for _ in range(100):\n"
        "    if os.sched_getscheduler(writer.pid) == os.SCHED_OTHER and len(os.sched_getaffinity(writer.pid)) > 1: break\n"
        "    time.sleep(0.05)\n"
        "print(os.sched_getscheduler(writer.pid), sorted(os.sched_getaffinity(writer.pid)))\n"
        "writer.close()\n"
    )
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    if done.stdout.startswith("refused"):
        pytest.skip(f"SCHED_FIFO not granted here: {done.stdout.strip()}")
    policy, cpus = done.stdout.strip().split(" ", 1)
    assert int(policy) == os.SCHED_OTHER
    assert eval(cpus) == sorted(os.sched_getaffinity(0))   # every CPU this test may use, not the loop's one


def test_a_writer_that_never_starts_is_one_line_and_is_ended(tmp_path, monkeypatch):
    """A hung writer (here: a stand-in that only sleeps) refuses the log within OPEN_TIMEOUT_S, and is killed."""
    import logs.writer

    stand_in = tmp_path / "hung-python"
    stand_in.write_text("#!/bin/sh\nexec sleep 60\n")
    stand_in.chmod(0o755)
    started: list[subprocess.Popen] = []
    real_popen = subprocess.Popen

    def recording_popen(*args, **kwargs):
        started.append(real_popen(*args, **kwargs))
        return started[-1]

    monkeypatch.setattr(logs.writer, "OPEN_TIMEOUT_S", 0.5)
    monkeypatch.setattr(logs.writer.sys, "executable", str(stand_in))
    monkeypatch.setattr(logs.writer.subprocess, "Popen", recording_popen)
    with pytest.raises(logs.writer.LogOpenError) as refused:
        LogWriter.open(tmp_path / "never.mcap", "a: 1\n", {}, "v", {})
    assert str(refused.value) == f"cannot create log: log writer process did not start within 0.5 s ({tmp_path / 'never.mcap'})"
    assert started and started[0].returncode is not None   # killed and reaped, not left sleeping
