"""Bit-for-bit digest of every cycle record of the cases of plans/paper.yaml and of the other laws, simulated.

A refactoring that must not change behaviour (the rig.config split, the laws' own parameter
models) keeps these digests identical: save them before, compare after.

    .venv/bin/python -m bench.sim_digest                       # print the table
    .venv/bin/python -m bench.sim_digest --save before.json    # keep the digests
    .venv/bin/python -m bench.sim_digest --compare before.json # exit 1 if any case differs

Each case runs as `rig test plans/paper.yaml` builds it for the sim target (every scenario, also
those the plan runs only on the emulator or the bus: their config is still a simulation case), and
EXTRA_CASES: the two-valve laws, the PVA baseline and the observer compensation.
Wall-clock fields of a record (compute_s, io_out_s, control_s, and overrun: compute_s past the
period) are left out: they measure this machine, not the loop. Every other field is hashed by its exact bytes (floats as IEEE doubles).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import struct
import sys
from collections.abc import Iterable
from dataclasses import fields
from pathlib import Path

from logs.record import CycleRecord
from rig.config import RigConfig, load_config
from rig.simulate import simulate
from rig.testplan.plan import expand, load_plan
from rig.testplan.targets import case_config

ROOT = Path(__file__).resolve().parents[1]
PLAN = ROOT / "plans" / "paper.yaml"
# The laws and the compensation the paper plan never runs, so that every law's parameters are covered.
EXTRA_CASES: dict[str, list[str]] = {
    "eq17": ["controller.name=eq17", "plant.valve.layout=two_three_port"],
    "eq20": ["controller.name=eq20", "plant.valve.layout=two_three_port"],
    "pid": ["controller.name=pid"],
    "eq16_fs45_observer": ["plant.friction.static_n=45", "controller.friction_compensation=observer"],
}
WALL_CLOCK_FIELDS = frozenset({"compute_s", "io_out_s", "control_s", "overrun"})
DIGESTED_FIELDS = tuple(f.name for f in fields(CycleRecord) if f.name not in WALL_CLOCK_FIELDS)


def record_bytes(record: CycleRecord) -> bytes:
    """The record's model-determined fields, exactly (a float by its 8 bytes, so -0.0 and nan payloads count)."""
    parts = []
    for name in DIGESTED_FIELDS:
        value = getattr(record, name)
        if isinstance(value, float):
            parts.append(struct.pack("<d", value))
        else:
            parts.append(repr(value).encode())
    return b"|".join(parts)


def digest(records: Iterable[CycleRecord]) -> tuple[str, int]:
    """sha256 over every cycle record in order, and how many there were."""
    sha = hashlib.sha256()
    count = 0
    for record in records:
        sha.update(record_bytes(record))
        count += 1
    return sha.hexdigest(), count


def case_configs(plan_path: Path = PLAN) -> dict[str, RigConfig]:
    """The plan's cases for the sim target, then EXTRA_CASES over the plan's base config."""
    cases = expand(load_plan(plan_path), plan_path)
    configs = {case.name: case_config(case, "sim") for case in cases}
    base = cases[0].config_path
    configs.update({name: load_config(base, overrides) for name, overrides in EXTRA_CASES.items()})
    return configs


def case_digests(plan_path: Path = PLAN) -> dict[str, dict[str, object]]:
    """Each case's name -> digest, cycle count and trip (None if it ran to the end)."""
    out: dict[str, dict[str, object]] = {}
    for name, config in case_configs(plan_path).items():
        outcome = simulate(config)
        sha, count = digest(outcome.result.records)
        out[name] = {"sha256": sha, "cycles": count, "trip": outcome.trip}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--save", type=Path, help="write the digests to this JSON file")
    parser.add_argument("--compare", type=Path, help="compare with digests saved by --save; exit 1 on a difference")
    args = parser.parse_args(argv)
    digests = case_digests()
    saved = json.loads(args.compare.read_text()) if args.compare else {}
    print(f"{'case':<40} {'cycles':>7}  {'sha256 (first 16)':<16}  {'trip':<10} {'vs saved' if saved else ''}")
    differ = []
    for name, row in digests.items():
        verdict = ""
        if saved:
            verdict = "same" if saved.get(name) == row else "DIFFERS"
            if verdict != "same":
                differ.append(name)
        print(f"{name:<40} {row['cycles']:>7}  {str(row['sha256'])[:16]}  {str(row['trip']):<10} {verdict}")
    missing = sorted(set(saved) - set(digests))
    if missing:
        differ += missing
        print(f"saved cases no longer run: {', '.join(missing)}")
    if args.save:
        args.save.write_text(json.dumps(digests, indent=1, sort_keys=True) + "\n")
    if saved:
        print(f"{len(digests) - len(differ)}/{len(digests)} cases bit-identical to {args.compare}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
