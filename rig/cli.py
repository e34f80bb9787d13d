"""`rig` command line: thin wrappers over the library (like python-can's can.logger).

Every user error ends as one line on stderr and exit code 2; a trip ends with
its reason and exit code 1; a traceback means a bug of ours.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import Any


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "handler"):
        parser.print_help()
        return 2
    try:
        return args.handler(args)
    except KeyboardInterrupt:
        print("rig: interrupted", file=sys.stderr)
        return 130
    except _user_errors() as exc:
        print(f"rig {args.command}: {exc}", file=sys.stderr)
        return 2


def _user_errors() -> tuple[type[BaseException], ...]:
    from rig.config import ConfigError
    from rig.rig_io import RigIOError

    errors: list[type[BaseException]] = [ConfigError, RigIOError, FileNotFoundError]
    try:
        from drivers.bus import BusOpenError
        errors.append(BusOpenError)
    except ImportError:
        pass
    return tuple(errors)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rig", description="Servo-pneumatic HIL rig: simulate, emulate, run, review.")
    sub = parser.add_subparsers(dest="command")

    def add(name: str, handler: Callable[[argparse.Namespace], int], help_text: str, config: bool = True) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_text, description=help_text)
        if config:
            p.add_argument("config", help="rig config (YAML), e.g. configs/paper.yaml")
            p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                           help="override a config key (repeatable), e.g. --set controller.name=eq19")
        p.set_defaults(handler=handler)
        return p

    p = add("simulate", _simulate, "run the loop against the in-process plant model on a simulated clock")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--log", metavar="OUT.mcap", help="write the run's MCAP log here (default: logging.directory)")
    p.add_argument("--no-log", action="store_true", help="write no log")

    p = add("run", _run, "run the loop against whatever answers on the configured CAN bus")
    p.add_argument("--duration", type=float, metavar="S", help="run for S seconds (holding the trajectory's end)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--log", metavar="OUT.mcap", help="write the run's MCAP log here (default: logging.directory)")
    p.add_argument("--no-log", action="store_true", help="write no log")
    p.add_argument("--rerun", action="store_true", help="stream live to a Rerun viewer on 127.0.0.1")
    p.add_argument("--quiet", action="store_true", help="no progress lines")

    p = add("emulate", _emulate, "impersonate the rig's devices on the CAN bus (plant emulator)")
    p.add_argument("--duration", type=float, metavar="S", help="exit after S seconds (default: until stopped)")
    p.add_argument("--lockstep", action="store_true", help="advance exactly one loop period per SYNC")
    p.add_argument("--fault", dest="faults", action="append", default=[], metavar="NAME=VALUE",
                   help="inject a fault, e.g. --fault drop_rate=0.01 --fault stuck_encoder_after_s=1")

    p = add("report", _report, "print the figures of a run from its log alone", config=False)
    p.add_argument("log", help="RUN.mcap")
    p.add_argument("--json", action="store_true")

    p = add("review", _review, "turn a log into a Rerun recording with a ready layout", config=False)
    p.add_argument("log", help="RUN.mcap")
    p.add_argument("--save", metavar="OUT.rrd", help="write the recording instead of opening the viewer")
    p.add_argument("--screenshot", metavar="OUT.png", help="render the layout headless to a PNG")

    p = add("recover", _recover, "rewrite a log cut short (writer killed) into a readable one", config=False)
    p.add_argument("log", help="damaged RUN.mcap")
    p.add_argument("out", help="recovered OUT.mcap")
    return parser


def _print_summary(summary: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary, default=_json_default))
    else:
        from logs.summary import format_summary

        print(format_summary(summary))


def _json_default(value: Any) -> Any:
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"cannot serialise {type(value).__name__}")


def _simulate(args: argparse.Namespace) -> int:
    from rig.config import load_config
    from rig.simulate import simulate

    config = load_config(args.config, args.overrides)
    outcome = simulate(config, log_path=args.log, write_log=not args.no_log)
    _print_summary(outcome.summary, args.json)
    if outcome.trip:
        print(f"rig simulate: TRIP: {outcome.trip}", file=sys.stderr)
        return 1
    return 0


def _run(args: argparse.Namespace) -> int:
    from rig.config import load_config
    from rig.run import run

    config = load_config(args.config, args.overrides)
    outcome = run(config, duration_s=args.duration, log_path=args.log, write_log=not args.no_log,
                  live_view=args.rerun, progress=not (args.quiet or args.json), restore_signals=False)
    _print_summary(outcome.summary, args.json)
    if outcome.trip:
        print(f"rig run: TRIP: {outcome.trip}", file=sys.stderr)
        return 1
    return 0


def _emulate(args: argparse.Namespace) -> int:
    from rig.config import load_config
    from rig.emulate import emulate

    overrides = list(args.overrides) + [f"emulator.faults.{item}" for item in args.faults]
    if args.lockstep:
        overrides.append("loop.lockstep=true")
    config = load_config(args.config, overrides)
    return emulate(config, duration_s=args.duration)


def _report(args: argparse.Namespace) -> int:
    from logs.report import report

    _print_summary(report(args.log), args.json)
    return 0


def _review(args: argparse.Namespace) -> int:
    from logs import rerun_convert

    if args.screenshot:
        rerun_convert.screenshot(args.log, args.screenshot)
        print(f"wrote {args.screenshot}")
    if args.save:
        rerun_convert.save_rrd(args.log, args.save)
        print(f"wrote {args.save}")
    if not (args.save or args.screenshot):
        rerun_convert.open_viewer(args.log)
    return 0


def _recover(args: argparse.Namespace) -> int:
    from logs.recover import recover

    result = recover(args.log, args.out)
    print(f"recovered into {args.out}: {result}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
