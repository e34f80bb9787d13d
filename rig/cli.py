"""`rig` command line: thin wrappers over the library (like python-can's can.logger).

Exit codes: 0 done; 1 a trip (its reason on stderr); 2 a user error (one line
naming the key, file or argument); 3 an internal error (a bug of ours: one
line, the traceback in a file named on that line, and on stderr with --debug);
130 interrupted. The valve is put safe on every one of these paths by the
loop and `rig run` themselves, before the error reaches this module.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import os
import sys
import tempfile
import traceback
from collections.abc import Callable
from typing import Any, NoReturn

EXIT_OK, EXIT_TRIP, EXIT_USER_ERROR, EXIT_INTERNAL_ERROR, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
EXIT_STDOUT_CLOSED = 141   # 128 + SIGPIPE: what a shell reports for a filter whose reader went away


# Commands that leave nothing open when their handler returns (no child process, bus, thread or
# viewer stream): the `rig` command ends them without the interpreter's teardown, which frees
# every module and object one by one (50-90 ms here, a sixth of a `rig simulate`).
_NOTHING_PENDING = frozenset({"simulate"})


def console_main() -> NoReturn:
    """The `rig` command (and `python -m rig.cli`); main() is the in-process entry tests call."""
    code = main(fast_exit=True)
    sys.exit(code)


def main(argv: list[str] | None = None, fast_exit: bool = False) -> int:
    """fast_exit: end the process as soon as a _NOTHING_PENDING command is done (the console)."""
    parser = _parser()
    args = parser.parse_args(argv)
    args.console = fast_exit   # only the console may leave signals ignored at its end (main() also runs in process)
    if not hasattr(args, "handler"):
        parser.print_help()
        return EXIT_USER_ERROR
    _route_library_logging(args.debug)
    code = _handle(args)
    if fast_exit and args.command in _NOTHING_PENDING:
        _exit_now(code)
    return code


def _exit_now(code: int) -> NoReturn:
    """os._exit once what was printed is out (a closed pipe on stdout changes nothing)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    logging.shutdown()
    os._exit(code)


def _stdout_to_devnull() -> None:
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


def _handle(args: argparse.Namespace) -> int:
    try:
        return args.handler(args)
    except KeyboardInterrupt:
        print("rig: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # The reader of stdout went away (`rig simulate | head -3`): end quietly, as a Unix filter
        # does, and point stdout at /dev/null so that the final flush cannot raise again.
        _stdout_to_devnull()
        return EXIT_STDOUT_CLOSED
    except _refusals() as exc:   # another master on the bus: nothing was sent, the run going on is untouched
        print(f"rig {_command_name(args)}: refused: {_one_line(exc)}", file=sys.stderr)
        return EXIT_TRIP
    except _user_errors() as exc:
        print(f"rig {args.command}: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USER_ERROR
    except Exception as exc:  # a bug of ours: one line, the detail in a file (and on stderr with --debug)
        detail = _save_traceback(args.command)
        if args.debug:
            traceback.print_exc()
        where = f"; traceback in {detail}" if detail else ""
        print(f"rig {args.command}: internal error: {type(exc).__name__}: {_one_line(exc)}{where} "
              "(rerun with --debug to print it)", file=sys.stderr)
        return EXIT_INTERNAL_ERROR


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= 400 else text[:397] + "..."


def _save_traceback(command: str) -> str | None:
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    try:
        fd, path = tempfile.mkstemp(prefix=f"rig-{command}-error-{stamp}-", suffix=".txt")
        with os.fdopen(fd, "w") as out:
            traceback.print_exc(file=out)
            for line in _LIBRARY_LOG.lines:
                print(line, file=out)
        return path
    except OSError:
        return None


class _Remember(logging.Handler):
    """Keeps the libraries' log lines (python-can's, say) for an internal error's detail file."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if len(self.lines) < 1000:
            self.lines.append(f"{record.levelname} {record.name}: {record.getMessage()}")


_LIBRARY_LOG = _Remember()


def _route_library_logging(debug: bool) -> None:
    """Libraries' warnings (python-can prints one when a bus fails to open) go to stderr only with --debug."""
    root = logging.getLogger()
    if _LIBRARY_LOG not in root.handlers:
        root.addHandler(_LIBRARY_LOG)
    if debug:
        logging.basicConfig(level=logging.INFO, stream=sys.stderr)


def _refusals() -> tuple[type[BaseException], ...]:
    from rig.rig_io import BusInUseError

    return (BusInUseError,)


def _command_name(args: argparse.Namespace) -> str:
    sub = getattr(args, "bus_command", None)
    return f"{args.command} {sub}" if sub else args.command


def _user_errors() -> tuple[type[BaseException], ...]:
    from logs.can_trace import TraceError
    from logs.disk import LogTargetError
    from logs.mcap_scan import LogError
    from logs.writer import LogOpenError
    from rig.config import ConfigError
    from rig.rig_io import RigIOError

    errors: list[type[BaseException]] = [ConfigError, RigIOError, LogError, LogTargetError, LogOpenError,
                                         FileNotFoundError, TraceError]
    try:
        from drivers.bus import BusOpenError
        errors.append(BusOpenError)
    except ImportError:
        pass
    return tuple(errors)


class _VersionAction(argparse.Action):
    """--version, looked up only when asked (importlib.metadata costs every other command start-up time)."""

    def __init__(self, option_strings: list[str], dest: str, help: str | None = None) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        from rig.run_log import software_version

        print(f"rig {software_version()}")
        parser.exit()


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rig", description="Servo-pneumatic HIL rig: simulate, emulate, run, review.")
    parser.add_argument("--debug", action="store_true", help="print the traceback of an internal error")
    parser.add_argument("--version", action=_VersionAction, help="print the version of rig and exit")
    sub = parser.add_subparsers(dest="command")

    def add(name: str, handler: Callable[[argparse.Namespace], int], help_text: str, config: bool = True) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="print the traceback of an internal error")
        if config:
            p.add_argument("config", help="rig config (YAML), e.g. configs/paper.yaml")
            p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                           help="override a config key (repeatable), e.g. --set controller.name=eq19")
            p.add_argument("--calibration", metavar="PATH",
                           help="calibration overlay from rig commission, merged over the config before --set")
        p.set_defaults(handler=handler)
        return p

    p = add("simulate", _simulate, "run the loop against the in-process plant model on a simulated clock")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--log", metavar="OUT.mcap", help="write the run's MCAP log here (default: logging.directory)")
    p.add_argument("--no-log", action="store_true", help="write no log")

    p = add("run", _run, "run the loop against whatever answers on the configured CAN bus")
    p.add_argument("--duration", metavar="S", help="run for S seconds (holding the trajectory's end)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--log", metavar="OUT.mcap", help="write the run's MCAP log here (default: logging.directory)")
    p.add_argument("--no-log", action="store_true", help="write no log")
    p.add_argument("--rerun", action="store_true", help="stream live to a Rerun viewer on 127.0.0.1")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--no-approach", action="store_true",
                   help="refuse to start unless the piston is at the trajectory's start (no approach move)")

    p = add("commission", _commission, "commission a cylinder: bus, sensors, valve, stroke, friction, tune (or all)")
    p.add_argument("step", help="bus | sensors | valve | stroke | friction | tune | all")
    p.add_argument("--yes", action="store_true", help="do not ask before moving the piston (unattended runs, CI)")
    p.add_argument("--report", metavar="DIR", help="write a report page with tables and plots of each step here")
    p.add_argument("--sim", action="store_true",
                   help="commission the in-process model (plant.* with emulator.plant.*, modelled sensors) instead of the bus")
    p.add_argument("--quiet", action="store_true", help="no progress lines")

    p = add("emulate", _emulate, "impersonate the rig's devices on the CAN bus (plant emulator)")
    p.add_argument("--duration", metavar="S", help="exit after S seconds (default: until stopped)")
    p.add_argument("--lockstep", action="store_true", help="advance exactly one loop period per SYNC")
    p.add_argument("--fault", dest="faults", action="append", default=[], metavar="NAME=VALUE",
                   help="inject a fault, e.g. --fault drop_rate=0.01 --fault stuck_encoder_after_s=1")

    bus = sub.add_parser("bus", help="the CAN bus: `rig bus scan|dump|replay ...`", description="the CAN bus")
    bus_sub = bus.add_subparsers(dest="bus_command", required=True, metavar="scan|dump|replay")   # alone: a usage error
    p = bus_sub.add_parser("scan", help="which nodes answer: NMT state, identity, device type against the config",
                           description="which nodes answer: NMT state, identity (0x1018), device type (0x1000)")
    p.add_argument("config", help="rig config (YAML), e.g. configs/emulator-udp.yaml")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(handler=_bus_scan)
    from rig.bus_trace_cli import add_commands as add_bus_trace_commands

    add_bus_trace_commands(bus_sub)   # rig bus dump, rig bus replay

    p = add("report", _report, "print the figures of a run from its log alone", config=False)
    p.add_argument("log", help="RUN.mcap")
    p.add_argument("--json", action="store_true")

    p = add("review", _review, "turn a log into a Rerun recording with a ready layout", config=False)
    p.add_argument("log", help="RUN.mcap")
    p.add_argument("--save", metavar="OUT.rrd", help="write the recording instead of opening the viewer")
    p.add_argument("--screenshot", metavar="OUT.png", help="render the layout headless to a PNG")

    from rig.testplan.cli import add_commands

    add_commands(sub)   # rig test, rig sweep

    from rig.service.cli import add_command as add_serve

    add_serve(sub)   # rig serve

    from rig.remote import add_command as add_remote

    add_remote(sub)   # rig remote

    p = add("export", _export, "write a run's CAN frames as a trace for bus tools (ASC, BLF, candump, TRC, CSV, MF4)",
            config=False)
    p.add_argument("log", help="RUN.mcap")
    p.add_argument("--can", required=True, metavar="OUT",
                   help="trace file; its suffix picks the format: .asc .blf .log (candump) .trc .csv .mf4")
    p.add_argument("--from", dest="t_from", type=float, metavar="S", help="from this run time (s; t = 0: tracking starts)")
    p.add_argument("--to", dest="t_to", type=float, metavar="S", help="up to this run time (s)")

    p = add("recover", _recover, "rewrite a log cut short (writer killed) into a readable one", config=False)
    p.add_argument("log", help="damaged RUN.mcap")
    p.add_argument("out", help="recovered OUT.mcap")
    return parser


def _print_summary(summary: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary, default=_json_default))
    else:
        from logs.summary import format_summary

        print(format_summary({k: v for k, v in summary.items() if k != "log_damage"}))   # the line says it


def _json_default(value: Any) -> Any:
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"cannot serialise {type(value).__name__}")


def _simulate(args: argparse.Namespace) -> int:
    from rig.config import load_config
    from rig.log_target import prepare_log_path, wants_log
    from rig.loop import StopRequest
    from rig.process import stop_on_signals
    from rig.simulate import simulate

    config = load_config(args.config, args.overrides, args.calibration)
    _warn_widened(config)
    path = prepare_log_path(config, "simulate", args.log) if wants_log(config, args.log, args.no_log) else None
    stop = StopRequest()
    # Ctrl-C ends the run as rig run's e-stop (exit 1), and what was simulated is still logged and summed up:
    # a second one while the log is written only repeats the request. The handlers are restored afterwards
    # (main() also runs in process: ignored signals would be inherited by everything it starts later).
    with stop_on_signals(lambda name: stop.request(f"e-stop: {name}")):
        outcome = simulate(config, log_path=path, stop=stop)
        _print_summary(outcome.summary, args.json)
    if outcome.trip:
        print(f"rig simulate: TRIP: {outcome.trip}", file=sys.stderr)
        return EXIT_TRIP
    if "log_error" in outcome.summary:
        print(f"rig simulate: {outcome.summary['log_error']}", file=sys.stderr)
        return EXIT_USER_ERROR
    return EXIT_OK


def _run(args: argparse.Namespace) -> int:
    from rig import build
    from rig.config import check_duration, check_run_length, load_config
    from rig.log_target import check_room_for_run, prepare_log_path, wants_log
    from rig.run import run

    duration_s = check_duration(args.duration)
    overrides = list(args.overrides) + (["trajectory.approach.enabled=false"] if args.no_approach else [])
    config = load_config(args.config, overrides, args.calibration)
    check_run_length(config, duration_s)
    _warn_widened(config)
    path = None
    if wants_log(config, args.log, args.no_log):
        path = prepare_log_path(config, "run", args.log)
        check_room_for_run(config, path, build.loop_settings(config, build.trajectory(config), duration_s).duration_s)
    outcome = run(config, duration_s=duration_s, log_path=path, write_log=path is not None,
                  live_view=args.rerun, progress=not (args.quiet or args.json), restore_signals=not args.console)
    _print_summary(outcome.summary, args.json)
    if outcome.summary.get("log_error"):
        print(f"rig run: {outcome.summary['log_error']}", file=sys.stderr)
    if outcome.trip:
        print(f"rig run: TRIP: {outcome.trip}", file=sys.stderr)
        return EXIT_TRIP
    return EXIT_USER_ERROR if outcome.summary.get("log_error") else EXIT_OK


def _commission(args: argparse.Namespace) -> int:
    from rig.commission.cli import commission_command

    return commission_command(args)


def _emulate(args: argparse.Namespace) -> int:
    from rig.config import check_duration, load_config
    from rig.emulate import emulate

    duration_s = check_duration(args.duration)
    overrides = list(args.overrides) + [f"emulator.faults.{item}" for item in args.faults]
    if args.lockstep:
        overrides.append("loop.lockstep=true")
    config = load_config(args.config, overrides)
    return emulate(config, duration_s=duration_s)


def _warn_widened(config) -> None:
    for line in config.widened_limits():
        print(f"warning: {line}", file=sys.stderr)


def _warn_damage(line: str | None, command: str) -> None:
    if line:
        print(f"rig {command}: {line}", file=sys.stderr)


def _bus_scan(args: argparse.Namespace) -> int:
    from rig.bus_scan import print_scan, problems_line, scan
    from rig.config import load_config

    reports, others = scan(load_config(args.config, args.overrides))
    print_scan(reports, others, args.json, sys.stdout)
    problems = problems_line(reports)
    if problems:
        print(f"rig bus scan: {problems}", file=sys.stderr)
        return 1
    return 0


def _report(args: argparse.Namespace) -> int:
    from logs.report import report

    figures = report(args.log)
    _print_summary(figures, args.json)
    _warn_damage(figures.get("log_damage_line"), "report")
    return 0


def _review(args: argparse.Namespace) -> int:
    from logs import rerun_convert
    from logs.reader import read_run

    run = read_run(args.log)
    _warn_damage(run.read_error, "review")
    if args.screenshot:
        rerun_convert.screenshot(args.log, args.screenshot)
        print(f"wrote {args.screenshot}")
    if args.save:
        rerun_convert.save_rrd(args.log, args.save, run=run)
        print(f"wrote {args.save}")
    if not (args.save or args.screenshot):
        rerun_convert.open_viewer(args.log)
    return 0


def _export(args: argparse.Namespace) -> int:
    from logs.can_trace import export_can

    result = export_can(args.log, args.can, args.t_from, args.t_to)
    print(result.line())
    _warn_damage(result.damage_line, "export")
    return 0


def _recover(args: argparse.Namespace) -> int:
    from logs.recover import recover

    result = recover(args.log, args.out)
    print(f"recovered into {args.out}: {result.line()}")
    _warn_damage(result.stopped_because, "recover")
    return 0


if __name__ == "__main__":
    console_main()
