"""Test plans: YAML in, validated scenarios out, expanded into the cases that run.

A plan names a base rig config and lists scenarios. A scenario carries config
overrides (the `--set` keys as a mapping), an optional trajectory section,
emulator faults, a run length, and pass criteria on the figures every run
reports (logs.summary). A `matrix:` of override lists makes one case per
combination, named by its values, as CI systems do.

    name: paper
    config: ../configs/paper.yaml          # relative to the plan file
    criteria: {trip: none}                 # every scenario's, merged under its own
    scenarios:
      - name: eq19
        set: {controller.name: eq19}
        criteria: {max_abs_error_m: {max: 6.0e-3}}
      - name: mass
        matrix: {plant.mass_kg: [8, 10, 12]}

Errors are one line naming the key (rig.config.ConfigError), as for configs.
"""

from __future__ import annotations

import difflib
import itertools
import json
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from logs.summary import SUMMARY_KEYS
from rig.config import ConfigError, Faults, StrictLoader

# Figures a criterion may test: the summary of every run, plus what the targets add.
FIGURES = tuple(k for k in SUMMARY_KEYS if k != "trips") + ("wall_s", "frames_bad", "peak_bus_load")
# Figures that depend on the wall clock even in a simulation (never the same twice).
TIMING_FIGURES = ("wall_s", "real_time_factor", "compute_p50_s", "compute_p99_s", "overruns",
                  "lateness_p50_s", "lateness_p99_s", "lateness_p999_s", "lateness_max_s", "slots_skipped",
                  "bus_load")
CHECKS = ("trip", "safe_command")
_NAME = re.compile(r"[A-Za-z0-9_.+-]+")


Target = Literal["sim", "emulator", "bus"]
TARGETS: tuple[Target, ...] = ("sim", "emulator", "bus")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Bound(_Strict):
    """Limits on one figure: absolute (min/max) or relative to another case's same figure."""

    min: float | None = None
    max: float | None = None
    min_ratio: float | None = Field(None, gt=0)
    max_ratio: float | None = Field(None, gt=0)
    of: str | None = None        # the case the ratios refer to (its name)

    @model_validator(mode="after")
    def _meaningful(self) -> Bound:
        if all(v is None for v in (self.min, self.max, self.min_ratio, self.max_ratio)):
            raise ValueError("give at least one of min, max, min_ratio, max_ratio")
        if (self.min_ratio is not None or self.max_ratio is not None) and not self.of:
            raise ValueError("of: min_ratio/max_ratio need the case they refer to (of: NAME)")
        if self.of and self.min_ratio is None and self.max_ratio is None:
            raise ValueError("of: only with min_ratio or max_ratio")
        if self.min is not None and self.max is not None and self.min > self.max:
            raise ValueError("min: must not exceed max")
        return self


class Criteria(_Strict):
    """Pass criteria: figures with bounds, the expected trip, the safe command in the log."""

    model_config = ConfigDict(extra="allow", frozen=True)
    # none: the run must end without a trip; any: a trip is expected, whatever it is;
    # other text: a trip whose reason contains it (case-insensitive); a list: any one of them.
    trip: str | list[str] | None = None
    safe_command: bool | None = None   # the last valve setpoint on the bus is the safe one (disabled, 0)

    @model_validator(mode="before")
    @classmethod
    def _figures_known(cls, data: Any) -> Any:
        if not isinstance(data, Mapping):
            return data
        for key in data:
            if key in CHECKS or key in FIGURES:
                continue
            match = difflib.get_close_matches(str(key), FIGURES + CHECKS, n=1)
            hint = f" (did you mean {match[0]}?)" if match else ""
            raise ValueError(f"{key}: not a figure a run reports{hint}")
        return data

    @model_validator(mode="after")
    def _bounds_valid(self) -> Criteria:
        for key, value in (self.model_extra or {}).items():
            try:
                Bound.model_validate(value)
            except ValidationError as exc:
                error = exc.errors()[0]
                where = ".".join(str(p) for p in error["loc"])
                raise ValueError(f"{key}{'.' + where if where else ''}: {error['msg'].removeprefix('Value error, ')}") from None
        return self

    def bounds(self) -> dict[str, Bound]:
        return {key: Bound.model_validate(value) for key, value in (self.model_extra or {}).items()}


class Scenario(_Strict):
    name: str
    description: str = ""
    config: str | None = None                       # replaces the plan's base config
    set: dict[str, Any] = Field(default_factory=dict)
    trajectory: dict[str, Any] = Field(default_factory=dict)
    faults: dict[str, Any] = Field(default_factory=dict)
    duration_s: float | None = Field(None, gt=0)     # run length; the trajectory's end is held after it ends
    realtime: bool = False                          # emulator target: wall clock instead of lockstep
    matrix: dict[str, list[Any]] = Field(default_factory=dict)
    criteria: dict[str, Any] = Field(default_factory=dict)
    targets: list[Target] = Field(default_factory=lambda: list(TARGETS))
    timeout_s: float = Field(300.0, gt=0)

    @field_validator("name")
    @classmethod
    def _plain_name(cls, name: str) -> str:
        if not _NAME.fullmatch(name):
            raise ValueError("use letters, digits and _ . + - only (it names files and test cases)")
        return name

    @field_validator("faults")
    @classmethod
    def _known_faults(cls, faults: dict[str, Any]) -> dict[str, Any]:
        Faults.model_validate(faults)
        return faults

    @field_validator("matrix")
    @classmethod
    def _lists(cls, matrix: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in matrix.items():
            if not values:
                raise ValueError(f"{key}: give at least one value")
        return matrix


class Plan(_Strict):
    name: str
    description: str = ""
    config: str
    set: dict[str, Any] = Field(default_factory=dict)
    criteria: dict[str, Any] = Field(default_factory=dict)
    scenarios: list[Scenario] = Field(min_length=1)

    @model_validator(mode="after")
    def _unique(self) -> Plan:
        names = [s.name for s in self.scenarios]
        doubles = sorted({n for n in names if names.count(n) > 1})
        if doubles:
            raise ValueError(f"scenarios: names must be unique ({', '.join(doubles)} twice)")
        return self


@dataclass(frozen=True)
class Case:
    """One run to make: a scenario with one combination of its matrix (picklable, for Dask)."""

    plan: str
    scenario: str
    name: str
    config_path: str
    overrides: tuple[str, ...]
    matrix_values: tuple[tuple[str, Any], ...]
    has_faults: bool
    duration_s: float | None
    realtime: bool
    targets: tuple[str, ...]
    timeout_s: float
    criteria: Criteria
    index: int = 0


def load_plan(path: str | Path) -> Plan:
    path = Path(path)
    try:
        data = yaml.load(path.read_text(), Loader=StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read plan ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark else ""
        raise ConfigError(f"{path}:{where} is not valid YAML ({getattr(exc, 'problem', exc)})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a plan is a mapping with name, config and scenarios")
    return validate_plan(data, source=str(path))


def validate_plan(data: dict[str, Any], source: str = "plan") -> Plan:
    try:
        plan = Plan.model_validate(data)
        for scenario in plan.scenarios:
            merged_criteria(plan, scenario)
    except ValidationError as exc:
        raise ConfigError(f"{source}: {_one_line(exc, data)}") from None
    _ratios_refer_to_cases(plan, source)
    return plan


def _ratios_refer_to_cases(plan: Plan, source: str) -> None:
    """A ratio's `of:` names a case of this plan: a typo is a user error now, not a failed case later."""
    names = [case_name(scenario.name, values) for scenario in plan.scenarios for values in _combinations(scenario)]
    for scenario in plan.scenarios:
        for key, bound in merged_criteria(plan, scenario).bounds().items():
            if bound.of is not None and bound.of not in names:
                match = difflib.get_close_matches(bound.of, names, n=1)
                hint = f" (did you mean {match[0]}?)" if match else f" (cases: {', '.join(names[:8])})"
                raise ConfigError(f"{source}: scenarios[{scenario.name}].criteria.{key}.of: "
                                  f"no case named {bound.of!r} in this plan{hint}")


def _combinations(scenario: Scenario) -> list[tuple[tuple[str, Any], ...]]:
    keys = list(scenario.matrix)
    if not keys:
        return [()]
    return [tuple(zip(keys, combination, strict=True))
            for combination in itertools.product(*(scenario.matrix[k] for k in keys))]


def case_name(scenario: str, values: tuple[tuple[str, Any], ...]) -> str:
    """A case is its scenario's name, with its matrix values: eq16[mass_kg=20,static_n=45]."""
    return scenario + (f"[{','.join(f'{_short(k)}={_text(v)}' for k, v in values)}]" if values else "")


def merged_criteria(plan: Plan, scenario: Scenario) -> Criteria:
    return Criteria.model_validate({**plan.criteria, **scenario.criteria})


def _one_line(exc: ValidationError, data: dict[str, Any]) -> str:
    error = exc.errors()[0]
    loc = list(error["loc"])
    # scenarios.3.criteria -> scenarios[eq19].criteria: the name is what the user sees in the file
    parts: list[str] = []
    node: Any = data
    for part in loc:
        if isinstance(part, int) and isinstance(node, list) and part < len(node):
            item = node[part]
            parts[-1] += f"[{item.get('name', part)}]" if isinstance(item, dict) else f"[{part}]"
            node = item
            continue
        parts.append(str(part))
        node = node.get(part) if isinstance(node, dict) else None
    key = ".".join(parts) or "plan"
    message = error["msg"].removeprefix("Value error, ")
    if error["type"] == "extra_forbidden":
        message = "unknown key"
    elif error["type"] == "missing":
        message = "missing"
    return f"{key}: {message}"


def plan_dir_path(plan_path: str | Path, relative: str) -> str:
    """A config named in a plan, relative to the plan's folder (absolute paths as they are)."""
    candidate = Path(relative)
    if not candidate.is_absolute():
        candidate = Path(plan_path).resolve().parent / candidate
    return str(candidate)


def override(key: str, value: Any) -> str:
    """KEY=VALUE as `--set` takes it (JSON is YAML, so lists, strings and null survive)."""
    return f"{key}={json.dumps(value)}"


def expand(plan: Plan, plan_path: str | Path, extra_overrides: list[str] | None = None) -> list[Case]:
    """Every case of the plan in file order; a matrix in key order, last key fastest (like CI systems)."""
    cases: list[Case] = []
    for scenario in plan.scenarios:
        base = plan_dir_path(plan_path, scenario.config or plan.config)
        fixed = [override(k, v) for k, v in plan.set.items()]
        fixed += [override(k, v) for k, v in scenario.set.items()]
        fixed += [override(f"trajectory.{k}", v) for k, v in scenario.trajectory.items()]
        fixed += [override(f"emulator.faults.{k}", v) for k, v in scenario.faults.items()]
        criteria = merged_criteria(plan, scenario)
        for values in _combinations(scenario):
            name = case_name(scenario.name, values)
            overrides = fixed + [override(k, v) for k, v in values] + list(extra_overrides or [])
            cases.append(Case(
                plan=plan.name, scenario=scenario.name, name=name, config_path=base,
                overrides=tuple(overrides), matrix_values=values, has_faults=bool(scenario.faults),
                duration_s=scenario.duration_s, realtime=scenario.realtime, targets=tuple(scenario.targets),
                timeout_s=scenario.timeout_s, criteria=criteria, index=len(cases),
            ))
    return cases


def _short(key: str) -> str:
    """The last part of a dotted key names a matrix value well enough (mass_kg=12)."""
    return key.rsplit(".", 1)[-1]


def _text(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else json.dumps(value) if not isinstance(value, str) else value
