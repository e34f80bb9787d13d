"""`rig test PLAN` and `rig sweep PLAN|CONFIG`: the command-line side (rig/cli.py registers them)."""

from __future__ import annotations

import argparse
import datetime as dt
import fnmatch
import sys
import time
from pathlib import Path
from typing import Any

from rig.config import ConfigError, StrictLoader


def add_commands(sub: Any) -> None:
    p = sub.add_parser("test", help="run a test plan and give verdicts (JUnit, HTML report)",
                       description="Run every case of a test plan (plans/*.yaml) and judge it by its criteria. "
                                   "Exit 1 when any case fails or cannot run.")
    p.add_argument("plan", help="test plan (YAML), e.g. plans/paper.yaml")
    _common(p)
    p.add_argument("--junit", metavar="FILE", help="write JUnit XML here")
    p.add_argument("--report", metavar="DIR", help="write an HTML report (index.html and plots) here")
    p.set_defaults(handler=_test)

    p = sub.add_parser("sweep", help="a matrix over numeric keys -> a table (CSV) and a heatmap or line plot",
                       description="Run a plan's matrix (or a config with --matrix) and tabulate and plot one figure.")
    p.add_argument("plan", help="test plan with a matrix, or a rig config with --matrix")
    _common(p)
    p.add_argument("--matrix", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="with a config: values of one key (repeatable), e.g. plant.mass_kg=8,10,12")
    p.add_argument("--figure", default="max_abs_error_m", help="figure to plot (a summary key; default max_abs_error_m)")
    p.add_argument("--x", help="matrix key along x (default: the first)")
    p.add_argument("--y", help="matrix key along y for a heatmap (default: the second, if any; 'none' for lines)")
    p.add_argument("--table", metavar="FILE.csv", help="table path (default OUT/sweep.csv)")
    p.add_argument("--plot", metavar="FILE.png", help="plot path (default OUT/sweep-FIGURE.png)")
    p.set_defaults(handler=_sweep)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--target", choices=("sim", "emulator", "bus"), default="sim",
                   help="sim: in process; emulator: starts `rig emulate` per case on a bus of its own "
                        "(lockstep unless the scenario says realtime); bus: a rig or emulator already answering")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key in every case (repeatable, applied last)")
    p.add_argument("--workers", type=int, default=0, metavar="N", help="run on a Dask LocalCluster of N workers")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on a running Dask scheduler")
    p.add_argument("--out", metavar="DIR", help="logs and per-case files (default runs/test-PLAN-DATE)")
    p.add_argument("--only", action="append", default=[], metavar="GLOB", help="run only cases matching (repeatable)")
    p.add_argument("--list", action="store_true", help="list the cases and exit")


def _cases(args: argparse.Namespace, plan_path: str, plan) -> list:
    from rig.testplan.plan import expand

    if args.workers < 0:
        raise ConfigError(f"--workers: must be >= 0, got {args.workers}")
    if args.workers and args.scheduler:
        raise ConfigError("--workers and --scheduler: give one (a LocalCluster, or a running scheduler)")
    cases = expand(plan, plan_path, args.overrides)
    if args.only:
        cases = [c for c in cases if any(fnmatch.fnmatchcase(c.name, pattern) for pattern in args.only)]
        if not cases:
            raise ConfigError(f"--only {' '.join(args.only)}: matches no case of {plan_path}")
    return cases


def _execute(args: argparse.Namespace, plan, cases: list) -> tuple[list, float, Path]:
    from rig.testplan.engine import Parallelism, run_cases
    from rig.testplan.targets import RunOptions

    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = Path(args.out or f"runs/test-{plan.name}-{stamp}")
    options = RunOptions(target=args.target, out_dir=str(out.resolve()))
    parallel = Parallelism(workers=args.workers, scheduler=args.scheduler)
    where = (f" on Dask ({args.scheduler or f'{args.workers} local workers'})" if parallel.wanted else "")
    print(f"rig {args.command} {plan.name}: {len(cases)} case(s), --target {args.target}{where}, logs in {out}",
          file=sys.stderr)
    started = time.perf_counter()
    results = run_cases(cases, options, parallel, progress=sys.stderr)
    return results, time.perf_counter() - started, out


def _test(args: argparse.Namespace) -> int:
    from rig.testplan.engine import count, format_table
    from rig.testplan.plan import load_plan

    plan = load_plan(args.plan)
    cases = _cases(args, args.plan, plan)
    if args.list:
        for case in cases:
            print(f"{case.name}  {' '.join(case.overrides)}")
        return 0
    results, wall_s, _ = _execute(args, plan, cases)
    print(format_table(results))
    _write_outputs(args, plan.name, results, wall_s)
    return _exit_code(count(results))


def _write_outputs(args: argparse.Namespace, plan_name: str, results: list, wall_s: float) -> None:
    if getattr(args, "junit", None):
        from rig.testplan.junit import write_junit

        print(f"wrote {write_junit(args.junit, plan_name, args.target, results, wall_s)}", file=sys.stderr)
    if getattr(args, "report", None):
        from rig.testplan.report import write_report

        print(f"wrote {write_report(args.report, plan_name, args.target, results, wall_s)}", file=sys.stderr)


def _exit_code(counts: dict[str, int]) -> int:
    if counts["failed"] or counts["errors"]:
        return 1
    if counts["tests"] and counts["skipped"] == counts["tests"]:
        print("rig test: no case ran (every case skipped for this target): that is no test", file=sys.stderr)
        return 1
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from rig.testplan.engine import count, format_table
    from rig.testplan.plan import load_plan, validate_plan
    from rig.testplan.sweep import plot_sweep, write_table

    plan_path = args.plan
    raw = _read_mapping(plan_path)
    if "scenarios" in raw:
        if args.matrix:
            raise ConfigError("--matrix: only with a config; a plan carries its matrix in its scenarios")
        plan = load_plan(plan_path)
    else:
        if not args.matrix:
            raise ConfigError(f"{plan_path}: a config needs --matrix KEY=V1,V2,... (or give a plan with a matrix)")
        plan = validate_plan({"name": Path(plan_path).stem, "config": str(Path(plan_path).resolve()),
                              "scenarios": [{"name": "sweep", "matrix": dict(_matrix(item) for item in args.matrix)}]},
                             source="--matrix")
    cases = _cases(args, plan_path, plan)
    if args.list:
        for case in cases:
            print(case.name)
        return 0
    x, y = _sweep_axes(args, plan_path, cases)   # a wrong --figure, --x or --y stops before the cases run
    results, wall_s, out = _execute(args, plan, cases)
    print(format_table(results))
    table = write_table(args.table or out / "sweep.csv", results)
    plot = plot_sweep(args.plot or out / f"sweep-{args.figure}.png", results, args.figure, x, y)
    print(f"wrote {table}\nwrote {plot}", file=sys.stderr)
    return _exit_code(count(results))


def _sweep_axes(args: argparse.Namespace, plan_path: str, cases: list) -> tuple[str, str | None]:
    from rig.testplan.plan import FIGURES
    from rig.testplan.sweep import matrix_keys

    keys = matrix_keys(cases)
    if not keys:
        raise ConfigError(f"{plan_path}: no matrix in these cases; nothing to sweep")
    if args.figure not in FIGURES:
        raise ConfigError(f"--figure: {args.figure} is not a figure a run reports")
    x = args.x or keys[0]
    y = None if args.y == "none" else (args.y or next((k for k in keys if k != x), None))
    for key in filter(None, (x, y)):
        if key not in keys:
            raise ConfigError(f"--x/--y: {key} is not a matrix key of this plan ({', '.join(keys)})")
    return x, y


def _read_mapping(path: str) -> dict[str, Any]:
    import yaml

    try:
        data = yaml.load(Path(path).read_text(), Loader=StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    except yaml.YAMLError:
        raise ConfigError(f"{path}: is not valid YAML") from None
    return data if isinstance(data, dict) else {}


def _matrix(item: str) -> tuple[str, list[Any]]:
    import yaml

    key, sep, text = item.partition("=")
    if not sep or not key.strip() or not text.strip():
        raise ConfigError(f"--matrix {item!r}: expected KEY=V1,V2,..., e.g. plant.mass_kg=8,10,12")
    try:
        return key.strip(), [yaml.load(v, Loader=StrictLoader) for v in text.split(",")]  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError:
        raise ConfigError(f"--matrix {item!r}: a value is not valid YAML; write plain values, e.g. 8,10,12") from None
