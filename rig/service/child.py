"""One job in its own process: `python -m rig.service.child JOB_DIR` (the service starts it; nobody else).

It runs today's code paths (rig.run.run, rig.simulate, the test plan engine, rig.commission) with their
real-time options, and talks to the service through three descriptors:
- stdin, the service's commands: `estop` (SIGTERM to itself: the commands' own e-stop path), `yes`/`no`
  (a commissioning question's answer). End of file: the service is gone; the job stops the same way.
- the live pipe (non-blocking): state, events and decimated cycle batches; a full pipe drops the batch,
  never the loop's deadline.
- the control pipe (blocking, written outside the cycle): `safe` once the safe command is on the bus,
  `question`, and the `result`.
It also dies with its parent: PR_SET_PDEATHSIG turns the service's death into a SIGTERM here.
"""

from __future__ import annotations

import argparse
import ctypes
import io
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO, cast

from logs.record import CanFrame, CycleRecord, Event, LoopState, LoopStats

PR_SET_PDEATHSIG = 1
SIDE_JOB_NICE = 10           # a job that does not move the rig (simulate, a plan in simulation or on the emulator)
LIVE_SAMPLE_HZ = 50.0        # cycles reach the clients at most this often
LIVE_BATCH_S = 0.04          # samples travel in batches this long: the pages redraw at 25 Hz
PIPE_ATOMIC_BYTES = 4096     # POSIX PIPE_BUF: a write this small is whole or not at all
_TERMINAL = (int(LoopState.STOP), int(LoopState.FAULT))
SAMPLE_FIELDS = ("t_s", "reference_m", "position_m", "error_m", "pressure_a_pa", "pressure_b_pa", "command_m")


def die_with_parent(parent_pid: int) -> None:
    """SIGTERM when the service dies (the e-stop path); the parent gone already: now."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        pass   # the stdin watcher below still notices
    if os.getppid() != parent_pid:
        os.kill(os.getpid(), signal.SIGTERM)


class Link:
    """The two pipes to the service."""

    def __init__(self, live_fd: int, control_fd: int) -> None:
        self.live_fd = live_fd
        self.control = os.fdopen(control_fd, "w", buffering=1)
        self.dropped = 0
        self.answers: list[str] = []
        self.answered = threading.Condition()
        self._lock = threading.Lock()

    def live(self, message: dict[str, Any]) -> None:
        """Best effort: a pipe the service has not drained loses this message, never a deadline."""
        data = (json.dumps(message, allow_nan=False, default=_plain) + "\n").encode()
        if len(data) > PIPE_ATOMIC_BYTES:
            self.dropped += 1
            return
        try:
            os.write(self.live_fd, data)
        except BlockingIOError:
            self.dropped += 1
        except OSError:
            self.dropped += 1

    def tell(self, message: dict[str, Any]) -> None:
        """What must arrive (safe, question, result): blocking, never from inside a cycle's budget."""
        with self._lock:
            try:
                self.control.write(json.dumps(message, default=_plain) + "\n")
                self.control.flush()
            except (OSError, ValueError):
                pass

    def watch_commands(self) -> None:
        """The service's commands on stdin; EOF (the service died): the e-stop path."""
        for line in sys.stdin:
            command = line.strip()
            if command == "estop":
                os.kill(os.getpid(), signal.SIGTERM)
            elif command in ("yes", "no"):
                with self.answered:
                    self.answers.append(command)
                    self.answered.notify_all()
        with self.answered:
            self.answers.append("no")
            self.answered.notify_all()
        os.kill(os.getpid(), signal.SIGTERM)


def _plain(value: Any) -> Any:
    if hasattr(value, "item"):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return str(value)


def _number(value: float) -> float | None:
    return None if value is None or not math.isfinite(value) else round(float(value), 7)


class LiveSink:
    """A sink (logs.sink.Sink): decimated cycles and the events to the live pipe, and `safe` on the
    control pipe as soon as the loop has put the valve safe (its last record after make_safe)."""

    def __init__(self, link: Link, period_s: float, paced: bool = False) -> None:
        self.link = link
        self.every = max(1, round(1.0 / (LIVE_SAMPLE_HZ * period_s)))
        self.batch = max(1, round(LIVE_BATCH_S * LIVE_SAMPLE_HZ))
        self.samples: list[list[float | None]] = []
        self.safe_said = False
        # paced (a simulation, faster than real time): a batch per LIVE_BATCH_S of wall time, its latest
        # samples; the whole recording is the job's Plots once it ends
        self.paced = paced
        self._sent_at = 0.0

    @property
    def failed(self) -> str | None:
        return None

    def write_cycle(self, record: CycleRecord, frames: Sequence[CanFrame] = ()) -> None:
        if record.state in _TERMINAL:
            self.say_safe(LoopState(record.state).name)
            return
        if record.cycle % self.every:
            return
        command = record.sent_a_m if math.isfinite(record.sent_a_m) else record.command_a_m
        self.samples.append([_number(record.t_s), _number(record.theta1_m), _number(record.position_m),
                             _number(record.position_m - record.theta1_m), _number(record.pressure_a_pa),
                             _number(record.pressure_b_pa), _number(command)])
        if len(self.samples) >= self.batch:
            if not self.paced:
                self.flush()
            elif time.monotonic() - self._sent_at >= LIVE_BATCH_S:
                self.flush()
                self._sent_at = time.monotonic()
            else:
                del self.samples[:-self.batch]

    def flush(self) -> None:
        if self.samples:
            self.link.live({"type": "cycles", "fields": SAMPLE_FIELDS, "samples": self.samples})
            self.samples = []

    def write_event(self, event: Event) -> None:
        message = {"type": "event", "t_s": _number(event.t_s), "level": event.level.name.lower(),
                   "kind": event.kind, "message": event.message[:1000]}
        self.link.live(message)
        if event.kind in ("state", "trip") and event.message.startswith(("STOP:", "FAULT:")):
            self.say_safe(event.message)

    def write_stats(self, stats: LoopStats) -> None:
        pass

    def say_safe(self, why: str) -> None:
        if not self.safe_said:
            self.safe_said = True
            self.flush()
            self.link.tell({"type": "safe", "why": why[:300], "at": time.time()})

    def close(self) -> None:
        self.flush()


# ----------------------------------------------------------------------------- the jobs


def _exit_code(outcome) -> int:
    """As the commands say it: 1 a trip, 2 a log that could not be written, 0 otherwise."""
    return 1 if outcome.trip else (2 if outcome.summary.get("log_error") else 0)


def _run(spec: dict[str, Any], job_dir: Path, link: Link) -> dict[str, Any]:
    from rig import build
    from rig.config import check_duration, load_config
    from rig.log_target import check_room_for_run, prepare_log_path
    from rig.run import run

    request = spec["request"]
    config = load_config(job_dir / "config.yaml")
    duration_s = check_duration(request.get("duration_s"), key="duration_s")
    path = prepare_log_path(config, "run", job_dir / "run.mcap")
    check_room_for_run(config, path, build.loop_settings(config, build.trajectory(config), duration_s).duration_s)
    link.tell({"type": "log", "path": str(path)})
    live = LiveSink(link, config.loop.period_s)
    outcome = run(config, duration_s=duration_s, log_path=path, progress=False, extra_sinks=[live])
    live.say_safe("run ended")
    code = _exit_code(outcome)
    return {"summary": outcome.summary, "trip": outcome.trip, "exit_code": code}


def _simulate(spec: dict[str, Any], job_dir: Path, link: Link) -> dict[str, Any]:
    """rig simulate's path (its log, its summary, its exit codes), streaming live as it simulates."""
    from logs.summary import format_summary
    from rig.config import load_config
    from rig.log_target import prepare_log_path
    from rig.loop import StopRequest
    from rig.process import stop_on_signals
    from rig.simulate import simulate

    config = load_config(job_dir / "config.yaml")
    path = prepare_log_path(config, "simulate", job_dir / "simulate.mcap")
    stop = StopRequest()
    live = LiveSink(link, config.loop.period_s, paced=True)
    with stop_on_signals(lambda name: stop.request(f"e-stop: {name}")):
        outcome = simulate(config, log_path=path, stop=stop, extra_sinks=[live])
    print(format_summary({k: v for k, v in outcome.summary.items() if k != "log_damage"}))
    code = _exit_code(outcome)
    return {"summary": outcome.summary, "trip": outcome.trip, "exit_code": code}


class LiveLines(io.TextIOBase):
    """A progress stream: each line to stderr (the job's output) and, as an event, to the live pipe."""

    def __init__(self, link: Link, kind: str) -> None:
        self.link, self.kind, self._partial = link, kind, ""

    def write(self, text: str) -> int:
        sys.stderr.write(text)
        lines = (self._partial + text).split("\n")
        self._partial = lines.pop()
        for line in filter(None, (line.strip() for line in lines)):
            self.link.live({"type": "event", "t_s": None, "level": "info", "kind": self.kind, "message": line[:1000]})
        return len(text)

    def flush(self) -> None:
        sys.stderr.flush()


def _test(spec: dict[str, Any], job_dir: Path, link: Link) -> dict[str, Any]:
    from rig.testplan.engine import Parallelism, count, format_table, run_cases
    from rig.testplan.junit import write_junit
    from rig.testplan.plan import expand, load_plan
    from rig.testplan.report import write_report
    from rig.testplan.targets import RunOptions

    request = spec["request"]
    target = {"rig": "bus"}.get(request["target"], request["target"])
    plan_path = job_dir / "plan.yaml"
    plan = load_plan(plan_path)
    cases = [c for c in expand(plan, plan_path, spec["overrides"]) if c.name in set(spec["cases"])]
    workers = spec.get("workers") or 0
    parallel = Parallelism(workers=workers, scheduler=spec.get("scheduler"))
    started = time.perf_counter()
    results = run_cases(cases, RunOptions(target=target, out_dir=str(job_dir / "cases")), parallel,
                        progress=cast(TextIO, LiveLines(link, "case")))
    wall_s = time.perf_counter() - started
    print(format_table(results))
    write_junit(job_dir / "junit.xml", plan.name, target, results, wall_s)
    write_report(job_dir / "report", plan.name, target, results, wall_s)
    counts = count(results)
    verdicts = [{"case": r.name, "verdict": r.verdict.value if hasattr(r.verdict, "value") else str(r.verdict),
                 "trip": r.trip, "error": r.error, "skipped": r.skipped,
                 "figures": {k: v for k, v in r.summary.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}}
                for r in results]
    failed = counts["failed"] or counts["errors"] or (counts["tests"] and counts["skipped"] == counts["tests"])
    return {"summary": counts, "verdicts": verdicts, "exit_code": 1 if failed else 0,
            "trip": next((r.trip for r in results if r.trip), None)}


def _commission(spec: dict[str, Any], job_dir: Path, link: Link) -> dict[str, Any]:
    from rig.commission.runner import commission, load
    from rig.commission.session import Session
    from rig.commission.steps import STEPS
    from rig.config import RigConfig

    request = spec["request"]
    steps = list(STEPS) if request["step"] == "all" else [request["step"]]
    calibration = job_dir / "calibration.yaml"
    # Each motion's log in the job's folder (its artifacts), not in the service's working directory's runs/.
    overrides = [f"logging.directory={json.dumps(str(job_dir / 'logs'))}"]
    config = load(job_dir / "config.yaml", overrides, calibration)

    class AskTheService(Session):
        """The "about to move" question goes to the service (awaiting_confirmation) and waits for its answer."""

        def confirm(self, what: str) -> None:
            from rig.commission.session import CommissionError

            self.say(f"about to move: {what}")
            with link.answered:
                link.answers.clear()
                link.tell({"type": "question", "text": f"about to move: {what}"})
                while not link.answers:
                    if self.stop_reason:   # an e-stop or cancel while asking: no motion, the step ends here
                        raise CommissionError(f"{self.stop_reason} while asking: {what}")
                    link.answered.wait(0.05)
                answer = link.answers.pop(0)
            link.tell({"type": "answered", "answer": answer})
            if answer != "yes":
                raise CommissionError(f"not confirmed: {what}")

    def motion_sinks(motion_config: RigConfig) -> list[LiveSink]:
        """Each motion streams live like a run (its time starts at 0 again: the page starts a new chart).
        Before it starts, the service hears it moves: the last motion's `safe` no longer answers an e-stop."""
        link.tell({"type": "moving"})
        return [LiveSink(link, motion_config.loop.period_s)]

    def report_so_far(outcome, still_to_come: list[str]) -> None:
        """Each step's tables and plots on the job's page as it completes: the report rewritten, and the
        service told which of the job's files changed (its artifacts list follows them)."""
        from rig.commission.report import write_report

        page = write_report(job_dir / "report", outcome, job_dir / "config.yaml", still_to_come)
        changed = [p.relative_to(job_dir).as_posix() for p in sorted(page.parent.iterdir()) if p.is_file()]
        if calibration.exists():
            changed.append(calibration.name)
        link.tell({"type": "report", "step": outcome.results[-1].name, "files": changed})

    session = AskTheService(config, sim=request.get("sim", False), progress=True, motion_sinks=motion_sinks)
    outcome = commission(job_dir / "config.yaml", overrides, steps, calibration, sim=request.get("sim", False),
                         report_dir=job_dir / "report", session=session, on_step=report_so_far)
    return {"summary": {"steps": steps, "calibration": str(calibration) if calibration.exists() else None},
            "trip": outcome.error, "exit_code": 1 if outcome.error else 0}


JOBS = {"run": _run, "simulate": _simulate, "test": _test, "commission": _commission}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rig.service.child")
    parser.add_argument("job_dir")
    parser.add_argument("--parent", type=int, required=True)
    parser.add_argument("--live-fd", type=int, required=True)
    parser.add_argument("--control-fd", type=int, required=True)
    parser.add_argument("--cpus", help="CPUs to run on (comma-separated): the machine's, not the service's")
    args = parser.parse_args(argv)
    die_with_parent(args.parent)
    if args.cpus:
        os.sched_setaffinity(0, {int(c) for c in args.cpus.split(",")})
    job_dir = Path(args.job_dir)
    spec = json.loads((job_dir / "spec.json").read_text())
    if not spec.get("moves_rig", True):
        os.nice(SIDE_JOB_NICE)   # its SCHED_OTHER work yields to the service and the rig's loop
    link = Link(args.live_fd, args.control_fd)
    threading.Thread(target=link.watch_commands, name="service-commands", daemon=True).start()
    link.live({"type": "state", "state": "running"})
    result: dict[str, Any] = {}

    def job(_args: argparse.Namespace) -> int:
        result.update(JOBS[spec["kind"]](spec, job_dir, link))
        return int(result.get("exit_code", 0))

    from rig.cli import _handle  # the commands' own mapping of errors to exit codes and one-line messages

    code = _handle(argparse.Namespace(handler=job, command=spec["kind"], debug=False))
    result.setdefault("exit_code", code)
    result["exit_code"] = code if code else result["exit_code"]
    result["live_dropped"] = link.dropped
    link.tell({"type": "result", **result})
    return code


if __name__ == "__main__":
    sys.exit(main())
