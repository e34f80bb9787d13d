"""`rig commission CONFIG STEP|all [--yes] [--calibration PATH] [--report DIR] [--sim]`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rig.commission import calibration
from rig.commission.runner import commission


def commission_command(args: argparse.Namespace) -> int:
    from rig.commission.steps import STEPS
    from rig.config import ConfigError

    if args.step not in STEPS + ("all",):
        raise ConfigError(f"step {args.step!r}: one of {', '.join(STEPS)} or all")
    steps = list(STEPS) if args.step == "all" else [args.step]
    path = Path(args.calibration) if args.calibration else calibration.default_path(args.config)
    outcome = commission(args.config, args.overrides, steps, path, sim=args.sim, assume_yes=args.yes,
                         progress=not args.quiet, report_dir=Path(args.report) if args.report else None)
    if outcome.error:
        print(f"rig commission: STOPPED: {outcome.error}", file=sys.stderr)
        return 1
    return 0
