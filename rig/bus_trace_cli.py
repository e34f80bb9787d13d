"""`rig bus dump` and `rig bus replay` on the command line (the work is in rig.bus_trace).

Only argparse here: building the `rig` parser must not import python-can (with asammdf installed,
python-can's can.io imports it, about a second of CPU).
"""

from __future__ import annotations

import argparse
import json
import sys


def add_commands(bus_sub: argparse._SubParsersAction) -> None:
    """`rig bus dump` and `rig bus replay` beside `rig bus scan`."""
    p = bus_sub.add_parser("dump", help="capture the configured bus into a trace file, sending nothing",
                           description="capture the configured bus into a trace file (.asc .blf .log .trc .csv "
                                       ".mf4), sending nothing; a summary per id at the end")
    p.add_argument("config", help="rig config (YAML), e.g. configs/emulator-udp.yaml")
    p.add_argument("out", help="trace file; its suffix picks the format")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--duration", metavar="S", help="stop after S seconds (default: at Ctrl-C)")
    p.add_argument("--json", action="store_true", help="the summary as one JSON object")
    p.set_defaults(handler=_dump_command)

    p = bus_sub.add_parser("replay", help="send a trace's frames on the configured bus with their spacing",
                           description="send a trace's frames on the configured bus with their recorded spacing")
    p.add_argument("trace", help="trace file (.asc .blf .log .trc .csv .mf4), e.g. from rig export or rig bus dump")
    p.add_argument("config", help="rig config (YAML): the bus, node ids and valve layout")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--speed", type=float, default=1.0, metavar="X", help="X times the recorded pace (default 1)")
    p.add_argument("--only-master", action="store_true",
                   help="send only what the rig sent (NMT, SYNC, setpoints, heartbeat, SDO requests)")
    p.set_defaults(handler=_replay_command)


def _dump_command(args: argparse.Namespace) -> int:
    from rig.bus_trace import dump
    from rig.config import check_duration, load_config

    duration_s = check_duration(args.duration)
    config = load_config(args.config, args.overrides)
    summary = dump(config, args.out, duration_s, out=sys.stderr if args.json else sys.stdout)
    if args.json:
        print(json.dumps({"frames": summary.frames, "seconds": summary.seconds, "ids": summary.rows(),
                          "write_error": summary.write_error}))
    else:
        print(summary.table())
    if summary.write_error:
        print(f"rig bus dump: {summary.write_error}", file=sys.stderr)
        return 2
    return 0


def _replay_command(args: argparse.Namespace) -> int:
    from rig.bus_trace import replay
    from rig.config import load_config

    config = load_config(args.config, args.overrides)
    summary = replay(config, args.trace, speed=args.speed, only_master=args.only_master)
    print(summary.line())
    return 130 if summary.stopped else 0
