"""A corpus of hostile configs, --set values and arguments, generated from the config's own fields.

Most cases are derived by walking `RigConfig`'s fields (every float gets inf, -inf
and nan; every number a boolean; every flag a non-boolean; every choice a typo),
so a key added tomorrow is probed without touching this file. The rest are the
classes a model walk cannot produce: physically impossible values, safety limits
switched off by a value, unreadable files, node-id collisions, log paths, bad
command-line arguments.

Every case must end with exit 2 and one stderr line that contains `names`.
"""

from __future__ import annotations

import itertools
import os
import random
import types
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

from pydantic import BaseModel

from rig.config import RigConfig

ROOT = Path(__file__).resolve().parents[2]
BASES = (ROOT / "configs" / "paper.yaml", ROOT / "configs" / "emulator-udp.yaml")


@dataclass(frozen=True)
class Case:
    id: str
    klass: str
    sets: tuple[str, ...] = ()
    command: str = "simulate"
    config: str | None = None          # None: a base config; else a file made by `files` (name) or a path
    extra: tuple[str, ...] = ()        # more arguments after the config
    names: str = ""                    # the stderr line must contain this (the key, file or argument)
    not_said: str = ""                 # ... and must not contain this (a misleading hint)
    base: int = 0


@dataclass(frozen=True)
class Leaf:
    key: str
    annotation: Any
    default: Any
    meta: list = field(default_factory=list)


def _unwrap(annotation: Any) -> Any:
    while get_origin(annotation) is Annotated:
        annotation = get_args(annotation)[0]
    return annotation


def _optional_inner(annotation: Any) -> Any:
    annotation = _unwrap(annotation)
    if get_origin(annotation) in (Union, types.UnionType):
        args = [a for a in get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return _unwrap(args[0])
    return annotation


def leaves(model: type[BaseModel] = RigConfig, prefix: str = "") -> Iterator[Leaf]:
    for name, info in model.model_fields.items():
        annotation = _optional_inner(info.annotation)
        key = f"{prefix}{name}"
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            yield from leaves(annotation, f"{key}.")
        else:
            yield Leaf(key, annotation, info.default, list(info.metadata))


def _may_be_infinite(leaf: Leaf) -> bool:
    return any(getattr(m, "allow_inf_nan", None) is True for m in leaf.meta)


def _literal_choices(annotation: Any) -> list[str]:
    if get_origin(annotation) is Literal:
        return [a for a in get_args(annotation) if isinstance(a, str)]
    return []


def _typo(choice: str) -> str:
    return choice.replace("_", "-") if "_" in choice else choice.upper()


def generated_cases() -> list[Case]:
    cases: list[Case] = []
    all_leaves = list(leaves())
    plant_leaves = [leaf for leaf in leaves(RigConfig.model_fields["plant"].annotation, "emulator.plant.")]
    for n, leaf in enumerate(all_leaves + plant_leaves):
        base = n % 2
        if leaf.annotation is float and not _may_be_infinite(leaf):
            for text in (".inf", "-.inf", ".nan"):
                cases.append(Case(f"{leaf.key}={text}", "inf/nan", (f"{leaf.key}={text}",), names=leaf.key, base=base))
        if leaf.annotation in (float, int):
            cases.append(Case(f"{leaf.key}=true", "boolean for a number", (f"{leaf.key}=true",), names=leaf.key, base=base))
        if leaf.annotation is bool:
            for text in ("maybe", "2"):
                cases.append(Case(f"{leaf.key}={text}", "non-boolean for a flag", (f"{leaf.key}={text}",),
                                  names=leaf.key, base=base))
        choices = _literal_choices(leaf.annotation)
        if choices and leaf.key.count(".") >= 1:
            wrong = _typo(choices[0])
            cases.append(Case(f"{leaf.key}={wrong}", "wrong enum string", (f"{leaf.key}={wrong}",),
                              names=f"did you mean '{choices[0]}'", base=base))
        origin = get_origin(leaf.annotation)
        if origin in (tuple, list) and leaf.default not in (None, [], ()) and isinstance(leaf.default, (list, tuple)):
            items = list(leaf.default)
            if all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in items):
                for index, text in itertools.product(range(len(items)), (".nan", ".inf")):
                    poisoned = [str(x) for x in items]
                    poisoned[index] = text
                    value = "[" + ",".join(poisoned) + "]"
                    cases.append(Case(f"{leaf.key}={value}", "inf/nan", (f"{leaf.key}={value}",), names=leaf.key,
                                      base=base))
    return cases


# Physically impossible values or limits switched off by a value: (set, key the message must name).
IMPOSSIBLE = [
    ("plant.mass_kg=0", "plant.mass_kg"), ("plant.mass_kg=-1", "plant.mass_kg"), ("plant.mass_kg=1e9", "plant.mass_kg"),
    ("plant.bore_m=0", "plant.bore_m"), ("plant.bore_m=3", "plant.bore_m"), ("plant.stroke_m=0", "plant.stroke_m"),
    ("plant.rod_m=0.05", "plant.rod_m"), ("plant.exhaust_pa=1e-9", "plant.exhaust_pa"),
    ("plant.exhaust_pa=0", "plant.exhaust_pa"), ("plant.supply_pa=0.5e5", "plant.supply_pa"),
    ("plant.supply_pa=1e300", "plant.supply_pa"), ("plant.temperature_k=0", "plant.temperature_k"),
    ("plant.temperature_k=-20", "plant.temperature_k"), ("plant.temperature_k=1e6", "plant.temperature_k"),
    ("plant.heat_ratio=1", "plant.heat_ratio"), ("plant.heat_ratio=5", "plant.heat_ratio"),
    ("plant.discharge_coefficient=1.5", "plant.discharge_coefficient"),
    ("plant.gas_constant_jpkgk=0", "plant.gas_constant_jpkgk"),
    ("plant.initial.position_m=0.9", "plant.initial.position_m"),
    ("plant.initial.pressure_a_pa=0", "plant.initial.pressure_a_pa"),
    ("plant.valve.max_spool_m=1e300", "plant.valve.max_spool_m"), ("plant.valve.max_spool_m=0", "plant.valve.max_spool_m"),
    ("plant.valve.dead_band_m=0.002", "plant.valve.dead_band_m"),
    ("plant.friction.viscous_nspm=-1", "plant.friction.viscous_nspm"),
    ("emulator.plant.mass_kg=0", "emulator.plant.mass_kg"), ("emulator.plant.bore_m=-1", "emulator.plant.bore_m"),
    ("emulator.faults.drop_rate=1.5", "emulator.faults.drop_rate"),
    ("emulator.sensors.encoder_resolution_m=0", "emulator.sensors.encoder_resolution_m"),
    ("controller.poles=[1,-15,-15]", "controller.poles"), ("controller.poles=[-15,-15]", "controller.poles"),
    ("controller.eq24.mu=0", "controller.eq24.mu"), ("estimator.window=2", "estimator.window"),
    ("trajectory.duration_s=0", "trajectory.duration_s"), ("trajectory.duration_s=-2", "trajectory.duration_s"),
    ("trajectory.duration_s=1e12", "trajectory.duration_s"), ("trajectory.hold_s=1e300", "trajectory.hold_s"),
    ("trajectory.amplitude_m=-1", "trajectory.amplitude_m"),
    ("loop.sensor_wait_s=0.002", "loop.sensor_wait_s"), ("loop.overrun_trip_after=-1", "loop.overrun_trip_after"),
    ("loop.arm_fresh_cycles=0", "loop.arm_fresh_cycles"), ("loop.arm_fresh_cycles=1e9", "loop.arm_fresh_cycles"),
    ("calibration.valve_null_offset_m=1", "calibration.valve_null_offset_m"),
]
SAFETY_OFF = [
    ("safety.following_error_m=1e300", "safety.following_error_m"),
    ("safety.following_error_m=0.9", "safety.following_error_m"),
    ("safety.following_error_m=5", "safety.following_error_m"),
    ("safety.following_error_m=0", "safety.following_error_m"),
    ("safety.soft_limits_m=[-1e9,1e9]", "safety.soft_limits_m"),
    ("safety.soft_limits_m=[0.5,-0.5]", "safety.soft_limits_m"),
    ("safety.pressure_range_pa=[0,8e5]", "safety.pressure_range_pa"),
    ("safety.pressure_range_pa=[0.3e5,1e12]", "safety.pressure_range_pa"),
    ("safety.pressure_range_pa=[0.3e5,5e6]", "safety.pressure_range_pa"),
    ("safety.pressure_range_pa=[-1,8e5]", "safety.pressure_range_pa"),
    ("safety.braking_mps2=1e300", "safety.braking_mps2"), ("safety.braking_mps2=0", "safety.braking_mps2"),
    ("safety.braking_mps2=5000", "safety.braking_mps2"),
    ("safety.stale_cycles=1e9", "safety.stale_cycles"), ("safety.stale_cycles=5000", "safety.stale_cycles"),
    ("safety.stale_cycles=0", "safety.stale_cycles"),
    ("safety.heartbeat_timeout_s=1e300", "safety.heartbeat_timeout_s"),
    ("safety.heartbeat_timeout_s=30", "safety.heartbeat_timeout_s"),
    ("safety.heartbeat_timeout_s=0", "safety.heartbeat_timeout_s"),
    ("safety.heartbeat_timeout_s=0.05", "safety.heartbeat_timeout_s"),   # shorter than the heartbeat period
    ("emulator.heartbeat_timeout_s=1e300", "emulator.heartbeat_timeout_s"),
    ("safety.widen=[soft_limits_m]", "safety.widen"), ("safety.widen=[everything]", "safety.widen"),
    ("safety.widen=true", "safety.widen"),
]
PERIODS_AND_RATES = [
    ("loop.period_s", ("1e-9", "0", "1e9", "-0.001")), ("simulate.substep_s", ("1e-12", "1e3")),
    ("emulator.substep_s", ("1e-12", "10")), ("emulator.idle_step_s", ("1e-12", "1e6")),
    ("can.heartbeat_period_s", ("1e-9", "1e9", "0")), ("can.bitrate", ("1", "1e12", "0")),
    ("emulator.heartbeat_timeout_s", ("1e-9", "1e9")), ("trajectory.period_s", ("1e-12", "1e12")),
    ("estimator.bandwidth_rad_s", ("0", "1e12")), ("emulator.faults.latency_s", ("1e6",)),
    ("loop.realtime.spin_s", ("1",)), ("loop.realtime.priority", ("0", "1000")),
    ("devices.rpdo_deadline_s", ("1e-9", "1e9")), ("devices.consumer_heartbeat_s", ("1e-9", "1e9")),
]
NODE_ROLES = ("rig", "encoder", "pressures", "valve_a", "valve_b")
SET_SYNTAX = [
    ("noequals", "--set"), ("=3", "--set"), ("plant..mass_kg=3", "--set plant..mass_kg"),
    ("plant.mass_kg.x=1", "plant.mass_kg"), ("plant=3", "plant"), ("plant.massa=3", "plant.massa"),
    ("controler.name=eq16", "controler"), ("controller.name=", "controller.name"),
    ("controller.name=eq99", "controller.name"), ("logging.enabled=yes please", "logging.enabled"),
]
MISLEADING = [   # (set, key named, what the issue found said instead)
    ("loop.period_s=.inf", "loop.period_s", "estimator"),
    ("controller.friction_compensation=maybe", "controller.friction_compensation", "plain number"),
    ("loop.arm_fresh_cycles=1e9", "loop.arm_fresh_cycles", "not fresh"),
]


def listed_cases() -> list[Case]:
    cases: list[Case] = []
    for n, (item, key) in enumerate(IMPOSSIBLE):
        cases.append(Case(item, "physically impossible", (item,), names=key, base=n % 2))
    for n, (item, key) in enumerate(SAFETY_OFF):
        cases.append(Case(item, "safety switched off by a value", (item,), names=key, base=n % 2))
    cases.append(Case("issue: nan limits + inf error + 0.9 m amplitude", "safety switched off by a value",
                      ("safety.soft_limits_m=[.nan,.nan]", "safety.following_error_m=.inf", "trajectory.amplitude_m=0.9"),
                      names="safety."))
    for key, values in PERIODS_AND_RATES:
        for value in values:
            cases.append(Case(f"{key}={value}", "tiny/huge period or rate", (f"{key}={value}",), names=key))
    for a, b in itertools.combinations(NODE_ROLES, 2):
        default = {"rig": 1, "encoder": 16, "pressures": 32, "valve_a": 48, "valve_b": 49}[a]
        cases.append(Case(f"can.nodes.{b}={default} (= {a})", "node-id collision", (f"can.nodes.{b}={default}",),
                          command="run", names=f"can.nodes.{b}", base=1))
    for role, value in itertools.product(("encoder", "valve_a"), ("0", "128", "-1", "0x80")):
        cases.append(Case(f"can.nodes.{role}={value}", "node id out of range", (f"can.nodes.{role}={value}",),
                          command="run", names=f"can.nodes.{role}", base=1))
    for item, key in SET_SYNTAX:
        cases.append(Case(f"--set {item}", "bad --set", (item,), names=key))
    for item, key, wrong in MISLEADING:
        cases.append(Case(f"message: {item}", "misleading message", (item,), names=key, not_said=wrong))
    for sets in (("can.interface=socketcan", "can.channel=nosuch0"), ("can.interface=nosuch", "can.channel=x"),
                 ("can.interface=virtual", "can.bitrate=true")):
        cases.append(Case(f"bus {' '.join(sets)}", "unusable can.channel", sets, command="run", names="can", base=1))
    for value in ("", " ", "[1,2]", "{a: 1}"):
        cases.append(Case(f"can.channel={value!r}", "unusable can.channel", (f"can.channel={value}",),
                          command="run", names="can.channel", base=1))
    for name in ("../../x", "a/b", "..", ".hidden", "/abs", "x" * 300, "nul\\0byte", "what?*"):
        cases.append(Case(f"logging.name={name[:20]!r}", "logging.name not a plain name", (f"logging.name={name}",),
                          names="logging.name"))
    for value in ("-1", "nan", "inf", "-inf", "0", "1e300", "abc", "", "80000"):
        for command in ("run", "emulate") if value != "80000" else ("run",):   # 22 h: too long for memory
            cases.append(Case(f"{command} --duration {value!r}", "--duration", (), command=command,
                              extra=(f"--duration={value}",), names="--duration", base=1))
    return cases


TMP = "{tmp}"   # file cases name their config under the corpus directory; write_files makes it


def file_contents() -> dict[str, bytes]:
    """Config files that are not configs."""
    paper = BASES[0].read_text()
    made: dict[str, bytes] = {
        "empty.yaml": b"",
        "comment-only.yaml": b"# nothing but a comment\n",
        "list.yaml": b"- plant\n- loop\n",
        "scalar.yaml": b"42\n",
        "tabs.yaml": b"plant:\n\tmass_kg: 3\n",
        "nul.yaml": b"plant:\n  mass_kg: 3\x00\n",
        "bad-indent.yaml": b"plant:\n  mass_kg: 3\n bore_m: 2\n",
        "duplicate-sections.yaml": (paper + "\nplant:\n  mass_kg: 3.0\n").encode(),
        "duplicate-nested.yaml": b"plant:\n  mass_kg: 3\n  mass_kg: 4\n",
        "alias-bomb.yaml": _alias_bomb(),
        "deep.yaml": b"[" * 20000 + b"]" * 20000,
        "huge.yaml": b"# padding\n" * 200_000,
        "utf16.yaml": "plant:\n  mass_kg: 3\n".encode("utf-16"),
        "section-scalar.yaml": b"plant: 3\n",
        "numeric-key.yaml": b"1: 2\n",
        "unknown-section.yaml": b"plants:\n  mass_kg: 3\n",
        "inf-in-file.yaml": paper.replace("mass_kg: 10.0", "mass_kg: .inf").encode(),
        "bool-in-file.yaml": paper.replace("mass_kg: 10.0", "mass_kg: true").encode(),
        "nan-limits.yaml": paper.replace("soft_limits_m: [-0.5, 0.5]", "soft_limits_m: [.nan, .nan]").encode(),
    }
    rng = random.Random(14)
    for seed in range(6):
        made[f"random-{seed}.yaml"] = bytes(rng.randrange(256) for _ in range(2000 + 500 * seed))
    return made


_FILE_NAMES = {"duplicate-sections.yaml": "duplicate key 'plant'", "duplicate-nested.yaml": "duplicate key 'mass_kg'",
               "empty.yaml": "empty", "comment-only.yaml": "empty", "section-scalar.yaml": "plant",
               "numeric-key.yaml": "1", "unknown-section.yaml": "plants", "inf-in-file.yaml": "plant.mass_kg",
               "bool-in-file.yaml": "plant.mass_kg", "nan-limits.yaml": "safety.soft_limits_m"}


def write_files(tmp: Path) -> None:
    for name, data in file_contents().items():
        (tmp / name).write_bytes(data)
    (tmp / "a-directory.yaml").mkdir(exist_ok=True)
    (tmp / "a-file").write_text("not a directory\n")


def file_cases() -> list[Case]:
    cases = [Case(f"file {name}", "unreadable or hostile file", config=f"{TMP}/{name}", names=_FILE_NAMES.get(name, name))
             for name in file_contents()]
    for path in ("/dev/zero", f"{TMP}/a-directory.yaml", f"{TMP}/missing.yaml"):
        cases.append(Case(f"file {os.path.basename(path)}", "unreadable or hostile file", config=path,
                          names=os.path.basename(path)))
    cases.append(Case("logging.directory is a file", "logging.directory a file",
                      (f"logging.directory={TMP}/a-file",), names="logging.directory"))
    cases.append(Case("logging.directory under a file", "logging.directory a file",
                      (f"logging.directory={TMP}/a-file/runs",), names="logging.directory"))
    return cases


def _alias_bomb() -> bytes:
    lines = ['a: &a ["x","x","x","x","x","x","x","x","x"]']
    for prev, name in zip("abcdefgh", "bcdefghi", strict=True):
        lines.append(f"{name}: &{name} [" + ",".join([f"*{prev}"] * 9) + "]")
    return ("\n".join(lines) + "\nplant: {mass_kg: 1.0}\n").encode()


def all_cases() -> list[Case]:
    return generated_cases() + listed_cases() + file_cases()
