"""Robustness figures (issue #14): the config corpus, a mutation fuzz of the example configs, random log damage.

    python -m bench.robustness [--damage N]

Prints three tables: the corpus of tests/robustness by class (how each case
ended), every numeric key of configs/*.yaml mutated eight ways through
`rig simulate` (what the rig did), and N random damages of a synthetic log
through report/recover (cycles read back against the cycles the damage took).
A traceback anywhere is counted, never hidden.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import io
import tempfile
from pathlib import Path

import numpy as np
import yaml

from rig.cli import main

ROOT = Path(__file__).resolve().parents[1]
OUTCOME = {0: "ran", 1: "trip", 2: "rejected (exit 2)", 3: "internal error (exit 3)"}


def _cli(argv: list[str]) -> tuple[int | str, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code: int | str = main(argv)
        except SystemExit as exc:
            code = f"exit {exc.code} (argparse)"
        except BaseException as exc:  # noqa: BLE001 - counted, not hidden
            code = f"raised {type(exc).__name__}"
    return code, out.getvalue(), err.getvalue()


def _table(title: str, header: list[str], rows: list[list[object]]) -> None:
    widths = [max(len(str(x)) for x in column) for column in zip(header, *rows, strict=True)]
    print(f"\n{title}")
    print("  ".join(f"{h:<{w}}" for h, w in zip(header, widths, strict=True)))
    for row in rows:
        print("  ".join(f"{x!s:<{w}}" for x, w in zip(row, widths, strict=True)))


def corpus() -> None:
    from tests.robustness.corpus import all_cases, write_files
    from tests.robustness.test_config_corpus import argv_of

    by_class: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    with tempfile.TemporaryDirectory() as tmp:
        write_files(Path(tmp))
        with contextlib.chdir(tmp):
            for case in all_cases():
                code, _, err = _cli(argv_of(case, Path(tmp)))
                lines = [line for line in err.splitlines() if line.strip()]
                good = code == 2 and len(lines) == 1 and case.names in lines[0] and "Traceback" not in err
                by_class[case.klass]["cases"] += 1
                by_class[case.klass]["one line naming the key, exit 2" if good else f"OTHER: {code}"] += 1
                by_class[case.klass]["traceback"] += "Traceback" in err
    rows = [[k, c["cases"], c["one line naming the key, exit 2"], c["traceback"],
             sum(v for key, v in c.items() if key.startswith("OTHER"))] for k, c in sorted(by_class.items())]
    rows.append(["total", *(sum(r[i] for r in rows) for i in range(1, 5))])
    _table("Config corpus (tests/robustness/corpus.py), in-process `rig` per case",
           ["class", "cases", "exit 2, one line, key named", "tracebacks", "anything else"], rows)


MUTATIONS = [("x1e6", lambda v: v * 1e6 if v else 1e6), ("x1e-6", lambda v: v * 1e-6 if v else 1e-6),
             ("negated", lambda v: -v if v else -1), ("zero", lambda v: 0), ("null", lambda v: None),
             ("text", lambda v: "abc"), ("list", lambda v: [v, v]), ("x3", lambda v: v * 3 if v else 3)]


def _numeric_leaves(tree, prefix=""):
    if isinstance(tree, dict):
        for key, value in tree.items():
            yield from _numeric_leaves(value, f"{prefix}{key}.")
    elif isinstance(tree, (int, float)) and not isinstance(tree, bool):
        yield prefix[:-1], tree


def fuzz() -> None:
    tally: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for base in sorted((ROOT / "configs").glob("*.yaml")):
        for key, value in _numeric_leaves(yaml.safe_load(base.read_text())):
            for name, mutate in MUTATIONS:
                text = yaml.safe_dump(mutate(value), default_flow_style=True).strip().removesuffix("...").strip()
                code, _, err = _cli(["simulate", str(base), "--no-log", "--set", f"{key}={text}"])
                outcome = OUTCOME.get(code, str(code)) if isinstance(code, int) else code
                if "Traceback" in err:
                    outcome += " + traceback"
                tally[name][outcome] += 1
    outcomes = sorted({o for c in tally.values() for o in c})
    rows = [[name, *(tally[name][o] for o in outcomes)] for name, _ in MUTATIONS]
    rows.append(["total", *(sum(tally[n][o] for n, _ in MUTATIONS) for o in outcomes)])
    _table("Mutation fuzz: every numeric key of configs/*.yaml, `rig simulate --set KEY=VALUE`",
           ["mutation", *outcomes], rows)


def damage(n: int) -> None:
    from mcap.reader import make_reader

    from logs.reader import read_run
    from logs.writer import InProcessLogWriter
    from tests.logs.conftest import write_synthetic_log

    rng = np.random.default_rng(14)
    rows = collections.Counter()
    with tempfile.TemporaryDirectory() as tmp:
        source = Path(tmp) / "intact.mcap"
        write_synthetic_log(InProcessLogWriter, source, n=3000)
        data = source.read_bytes()
        with open(source, "rb") as stream:
            chunks = make_reader(stream).get_summary().chunk_indexes
        for i in range(n):
            kind = ["overwrite 256 B", "overwrite 16 B", "truncate", "overwrite + truncate"][i % 4]
            damaged = bytearray(data)
            at = int(rng.integers(8, len(data) - 300))
            if kind.startswith("overwrite"):
                size = 256 if "256" in kind else 16
                damaged[at : at + size] = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
            if "truncate" in kind:
                damaged = damaged[: int(rng.integers(at, len(data)))]
            path = Path(tmp) / f"d{i}.mcap"
            path.write_bytes(bytes(damaged))
            code, out, err = _cli(["report", str(path)])
            recovered, _, rerr = _cli(["recover", str(path), str(Path(tmp) / f"r{i}.mcap")])
            rows[(kind, "traceback")] += "Traceback" in err + rerr
            rows[(kind, "cases")] += 1
            if code == 0:
                run = read_run(path)
                cycles = run.cycles["cycle"]
                garbage = bool(np.any(np.diff(cycles) <= 0) or np.any((cycles < 0) | (cycles >= 3000)))
                rows[(kind, "garbage read as data")] += garbage
                rows[(kind, "read, damage named")] += bool(run.damage) or run.complete
                rows[(kind, "cycles read")] += run.n_cycles
                named = sum(d.cycles_lost or 0 for d in run.damage)
                rows[(kind, "cycles lost, named")] += named
                rows[(kind, "cycles lost, unnamed")] += 3000 - run.n_cycles - named
            else:
                rows[(kind, "exit 2, one line")] += code == 2 and len(err.strip().splitlines()) == 1
            rows[(kind, "recover ok")] += recovered in (0, 2)
    kinds = ["overwrite 256 B", "overwrite 16 B", "truncate", "overwrite + truncate"]
    columns = ["cases", "read, damage named", "exit 2, one line", "garbage read as data", "cycles read",
               "cycles lost, named", "cycles lost, unnamed", "traceback"]
    _table(f"Random damage of a 3000-cycle synthetic log ({len(chunks)} chunks), `rig report` and `rig recover`",
           ["damage", *columns], [[k, *(rows[(k, c)] for c in columns)] for k in kinds])
    print("(cycles lost, unnamed: a cut with no summary left cannot know how many cycles followed)")


def _main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--damage", type=int, default=80, help="random log damages to try")
    args = parser.parse_args()
    corpus()
    fuzz()
    damage(args.damage)


if __name__ == "__main__":
    _main()
