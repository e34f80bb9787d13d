"""Run one case on a target and return what it measured (no verdict here: rig.testplan.verdict judges).

- sim: `rig simulate` in this process (the loop, controller and model on a simulated clock).
- emulator: `rig emulate` and `rig run` as two processes on a bus of the case's own: udp_multicast
  in a private network namespace made for this case (nothing can reach another case's bus), or the
  configured SocketCAN channel (one kernel bus: cases there run one after the other). Lockstep
  unless the scenario says real time.
- bus: `rig run` against whatever already answers on the configured bus (a rig or an emulator).

Every case writes its MCAP log; a downsampled trace of it travels back for the report's plot.
"""

from __future__ import annotations

import json
import os
import selectors
import socket
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.config import ConfigError, RigConfig, config_to_yaml, load_config
from rig.netns import UDP_CHANNEL, NetnsUnavailable, network_namespace
from rig.process import stop_process
from rig.testplan.plan import Case, override
from rig.testplan.verdict import CaseResult

TARGETS = ("sim", "emulator", "bus")
TRACE_POINTS = 1500
_TAIL_LINES = 12


@dataclass(frozen=True)
class RunOptions:
    """What every case of one `rig test` shares (picklable)."""

    target: str
    out_dir: str                 # one sub-folder per case: its config, log and process output
    trace: bool = True           # keep a downsampled trace for the report's plot


def isolated_bus(config: RigConfig) -> bool:
    """Whether the emulator target gives this case a bus of its own (a private namespace)."""
    return config.can.interface in (None, "udp_multicast")


def case_config(case: Case, target: str) -> RigConfig:
    """The case's config: base file, plan and scenario overrides, run length, lockstep for the emulator."""
    overrides = list(case.overrides)
    if target == "emulator":
        overrides.insert(0, override("loop.lockstep", not case.realtime))
        if not case.realtime:
            # Lockstep gains nothing from SCHED_FIFO and pinning; cases in parallel must not share pinned CPUs.
            # Its heartbeat watchdogs count loop periods on both sides (rig.can_io, plant_emulator.node_time),
            # so the config's heartbeat times hold however slowly a busy machine runs the two processes.
            overrides.insert(1, override("loop.realtime.enabled", False))
    config = load_config(case.config_path, overrides)
    if case.duration_s is not None:
        hold = case.duration_s - config.trajectory.length_s()
        if hold < -1e-12:
            raise ConfigError(f"scenario {case.scenario}: duration_s {case.duration_s:g} s is shorter than the "
                              f"trajectory ({config.trajectory.length_s():g} s)")
        config = load_config(case.config_path, overrides + [override("trajectory.hold_s", max(hold, 0.0))])
    return config


def run_case(case: Case, options: RunOptions) -> CaseResult:
    """One case on options.target; never raises (a failure to run is the result's error)."""
    result = CaseResult(name=case.name, scenario=case.scenario, index=case.index, target=options.target,
                        matrix_values=case.matrix_values, ran_in=f"{socket.gethostname()}:{os.getpid()}")
    started, cpu_started = time.perf_counter(), time.process_time()
    try:
        if options.target not in case.targets:
            result.skipped = f"scenario runs on {', '.join(case.targets)} only"
        elif case.has_faults and options.target != "emulator":
            result.skipped = "faults are injected by the emulator: run with --target emulator"
        else:
            config = case_config(case, options.target)
            case_dir = Path(options.out_dir) / _file_name(case.name)
            case_dir.mkdir(parents=True, exist_ok=True)
            if options.target == "sim":
                _run_sim(config, case_dir, result)
            else:
                _run_processes(config, case, options.target, case_dir, result)
            if result.log_path and Path(result.log_path).exists():
                _from_log(config, Path(result.log_path), result, options.trace)
    except ConfigError as exc:
        result.error = f"config: {exc}"
    except Exception as exc:  # noqa: BLE001 - one broken case must not take the whole plan down
        result.error = f"internal error: {exc!r}\n{traceback.format_exc(limit=8)}"
    result.wall_s = time.perf_counter() - started
    result.cpu_s = time.process_time() - cpu_started
    return result


def _file_name(case_name: str) -> str:
    return "".join(c if c.isalnum() or c in "_.+-=," else "_" for c in case_name)


# ------------------------------------------------------------------------- sim


def _run_sim(config: RigConfig, case_dir: Path, result: CaseResult) -> None:
    from rig.simulate import simulate

    (case_dir / "config.yaml").write_text(config_to_yaml(config))
    outcome = simulate(config, log_path=case_dir / "run.mcap")
    result.summary = _plain(outcome.summary)
    result.trip = outcome.trip
    result.log_path = str(outcome.log_path) if outcome.log_path else None
    if "log_error" in outcome.summary:
        result.error = f"log: {outcome.summary['log_error']}"


# ------------------------------------------------------------------- processes


def _run_processes(config: RigConfig, case: Case, target: str, case_dir: Path, result: CaseResult) -> None:
    if config.can.interface == "virtual":
        raise ConfigError("can.interface: virtual is in-process only; the emulator and bus targets need a "
                          "transport between processes (udp_multicast, socketcan)")
    isolate = target == "emulator" and isolated_bus(config)
    if isolate:
        config = RigConfig.model_validate(
            {**config.model_dump(mode="json"),
             "can": {**config.can.model_dump(mode="json"), "interface": "udp_multicast", "channel": UDP_CHANNEL,
                     "bitrate": None}})
    config_file = case_dir / "config.yaml"
    config_file.write_text(config_to_yaml(config))
    log = case_dir / "run.mcap"
    if isolate:
        try:
            with network_namespace(prefix=f"rigtest-{os.getpid()}") as ns:
                _emulate_and_run(ns.command, config_file, log, case, result, emulate=True)
        except NetnsUnavailable as exc:
            raise ConfigError(f"--target emulator over udp_multicast needs a private network namespace: {exc}; "
                              "or give a SocketCAN bus (--set can.interface=socketcan --set can.channel=vcan0)") from None
    else:
        _emulate_and_run(list, config_file, log, case, result, emulate=target == "emulator")


def _rig(*args: str) -> list[str]:
    return [sys.executable, "-m", "rig.cli", *args]


def _emulate_and_run(wrap: Callable[[Sequence[str]], list[str]], config_file: Path, log: Path, case: Case, result: CaseResult, emulate: bool) -> None:
    """`rig emulate` (when asked) until it is ready, then `rig run`; the emulator is stopped afterwards."""
    emulator = None
    emulator_out = ""
    if emulate:
        emulator = subprocess.Popen(wrap(_rig("emulate", str(config_file))), stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True, start_new_session=True)
        ready = _first_line(emulator, timeout_s=120.0)
        if "ready" not in ready:
            out, err = stop_process(emulator)
            result.error = f"emulator did not get ready: {(ready + out + err).strip()[-800:]}"
            return
    try:
        done = subprocess.run(wrap(_rig("run", str(config_file), "--json", "--quiet", "--log", str(log))),
                              capture_output=True, text=True, timeout=case.timeout_s)
    except subprocess.TimeoutExpired:
        result.error = f"rig run did not finish within {case.timeout_s:g} s (scenario timeout_s)"
        done = None
    finally:
        if emulator is not None:
            out, err = stop_process(emulator)
            emulator_out = (out + err).strip()
            if emulator.returncode != 0 and result.error is None:
                result.error = f"emulator exited {emulator.returncode}: {_tail(emulator_out)}"
            elif "Traceback" in emulator_out and result.error is None:
                result.error = f"emulator crashed: {_tail(emulator_out)}"
    if done is None:
        return
    (log.parent / "rig-run.stderr").write_text(done.stderr)
    if emulator_out:
        (log.parent / "emulator.out").write_text(emulator_out)
    result.output = "\n".join(filter(None, [_tail(done.stderr), _tail(emulator_out)]))
    result.log_path = str(log) if log.exists() else None
    if "Traceback" in done.stderr or done.returncode not in (0, 1):
        result.error = result.error or f"rig run exited {done.returncode}: {_tail(done.stderr)}"
        return
    try:
        result.summary = _plain(json.loads(done.stdout))
    except json.JSONDecodeError:
        result.error = result.error or f"rig run printed no summary: {_tail(done.stdout + done.stderr)}"
        return
    result.trip = _trip_reason(done.stderr, result.summary) if done.returncode == 1 else None


def _trip_reason(stderr: str, summary: dict[str, Any]) -> str:
    for line in reversed(stderr.splitlines()):
        if line.startswith("rig run: TRIP: "):
            return line.removeprefix("rig run: TRIP: ")
    trips = summary.get("trips") or []
    return str(trips[-1]) if trips else "exit code 1"


def _first_line(proc: subprocess.Popen, timeout_s: float) -> str:
    assert proc.stdout is not None
    with selectors.DefaultSelector() as selector:
        selector.register(proc.stdout, selectors.EVENT_READ)
        if not selector.select(timeout_s):
            return ""
    return proc.stdout.readline()


def _tail(text: str) -> str:
    return "\n".join(text.strip().splitlines()[-_TAIL_LINES:])


def _plain(summary: dict[str, Any]) -> dict[str, Any]:
    """JSON-plain values (numpy scalars travel badly and print worse)."""
    return json.loads(json.dumps(summary, default=lambda v: v.item() if hasattr(v, "item") else str(v)))


# ------------------------------------------------------------------------ logs


def _from_log(config: RigConfig, log: Path, result: CaseResult, trace: bool) -> None:
    from logs.reader import read_run

    run = read_run(log)
    if trace:
        result.trace = _trace(run.cycles)
    if len(run.frames):
        result.safe_command, result.safe_command_detail = safe_command_sent(run, config)
    else:
        result.safe_command_detail = "no CAN frames in this log (a simulation has no bus)"


def _trace(cycles: dict[str, np.ndarray]) -> dict[str, list[float]]:
    from logs.record import LoopState

    if "t_s" not in cycles or not len(cycles["t_s"]):
        return {}
    keep = np.asarray(cycles["state"]) == int(LoopState.RUN) if "state" in cycles else np.ones(len(cycles["t_s"]), bool)
    stride = max(1, int(np.ceil(keep.sum() / TRACE_POINTS)))

    def column(name: str) -> np.ndarray:
        return np.asarray(cycles[name], dtype=float)[keep][::stride] if name in cycles else np.array([])

    truth, measured = column("true_position_m"), column("position_m")
    position = np.where(np.isnan(truth), measured, truth) if truth.size else measured
    series = {"t_s": column("t_s"), "theta1_m": column("theta1_m"), "position_m": position,
              "sent_a_m": column("sent_a_m"), "sent_b_m": column("sent_b_m"),
              "spool_actual_a_m": column("spool_actual_a_m")}
    series["error_m"] = series["position_m"] - series["theta1_m"]
    return {k: [float(x) for x in v] for k, v in series.items() if v.size and not np.all(np.isnan(v))}


def safe_command_sent(run, config: RigConfig) -> tuple[bool, str]:
    """Whether the last setpoint the rig sent to each valve was the safe one (amplifier disabled, 0)."""
    from drivers.protocol import CanProtocol, ControlWord
    from rig.build import node_ids

    protocol = CanProtocol(node_ids(config.can.nodes))
    valves = 2 if config.plant.valve.layout == "two_three_port" else 1
    frames = run.frames.to_can_frames()
    notes, ok = [], True
    for index in range(valves):
        frame_id = protocol.ids.valve_setpoint[index]
        sent = [f for f in frames if f.arbitration_id == frame_id and not f.is_rx]
        name = "AB"[index]
        if not sent:
            ok = False
            notes.append(f"valve {name}: no setpoint frame ({frame_id:#05x}) sent")
            continue
        codec = protocol.codec_for_id(frame_id)
        assert codec is not None
        values = codec.decode(sent[-1].data)
        control = int(values[codec.index("ControlWord")])
        setpoint = float(values[codec.index("Setpoint")])
        safe = not (control & ControlWord.ENABLE) and setpoint == 0.0
        ok = ok and safe
        notes.append(f"valve {name}: last setpoint {frame_id:#05x} control word {control:#04x} "
                     f"setpoint {setpoint:g} ({'safe' if safe else 'NOT SAFE'}) of {len(sent)} sent")
    return ok, "; ".join(notes)
