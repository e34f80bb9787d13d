"""What a client may submit, validated completely before anything is queued.

The same checks and one-line messages as the commands: `rig run`'s (the config with its overrides,
--duration), `rig test`'s (the plan, its cases, --only), `rig commission`'s (the step). A job's
config is always the service's rig (CONFIG of `rig serve`) with the job's overrides: the bus and
its nodes belong to the service, so no override may touch `can.*`.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field

from rig.config import (
    ConfigError,
    RigConfig,
    StrictLoader,
    check_duration,
    check_run_length,
    config_to_yaml,
    load_config,
)

KINDS = ("run", "test", "commission", "simulate")
PLAN_MAX_BYTES = 256 * 1024
# A rig job's default time limit: its run length plus this (bring-up, the approach move, the log's close).
DURATION_MARGIN_S = 60.0
COMMISSION_STEP_LIMIT_S = 600.0


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")
    priority: int = Field(0, ge=-1000, le=1000, description="higher runs first; then submission time")
    set: list[Annotated[str, Field(max_length=2000)]] = Field(
        default_factory=list, max_length=200, description="config overrides KEY=VALUE, as --set")
    queue_timeout_s: float | None = Field(None, gt=0, le=7 * 86400, description="cancelled if not started by then")
    max_duration_s: float | None = Field(None, gt=0, le=86400, description="past it, e-stop")


class RunRequest(_Request):
    kind: Literal["run"]
    duration_s: float | None = Field(None, description="as rig run --duration")
    no_approach: bool = False


class SimulateRequest(_Request):
    kind: Literal["simulate"]


class TestRequest(_Request):
    kind: Literal["test"]
    target: Literal["rig", "emulator", "sim"] = "sim"
    plan: str | None = Field(None, max_length=1000, description="a plan file on the service's side (relative to "
                                                               "its working directory)")
    plan_yaml: str | None = Field(None, max_length=PLAN_MAX_BYTES, description="the plan's text (rig remote sends it)")
    plan_name: str | None = Field(None, max_length=200, description="the plan file's name, for messages")
    only: list[Annotated[str, Field(max_length=200)]] = Field(default_factory=list, max_length=100)


class CommissionRequest(_Request):
    kind: Literal["commission"]
    step: str = Field(..., max_length=40, description="a step of rig commission, or all")
    sim: bool = Field(False, description="the in-process model instead of the rig (moves nothing)")


JobRequest = Annotated[RunRequest | SimulateRequest | TestRequest | CommissionRequest, Field(discriminator="kind")]


@dataclass
class Prepared:
    """A validated job: what the store keeps and what the child runs."""

    kind: str
    moves_rig: bool
    request: dict[str, Any]
    config_yaml: str
    config_name: str
    max_duration_s: float | None
    plan_text: str | None = None     # test: the plan as the child will read it (config path made absolute)
    cases: list[str] = field(default_factory=list)
    overrides: list[str] = field(default_factory=list)   # test: every case's, the service's bus last (target rig)
    controller: str = ""             # the law and its friction compensation, as the job list shows it


def controller_of(config: RigConfig) -> str:
    """`eq16`, `eq24 + paper`, `eq16 + observer`: what the history is filtered and read by."""
    law = config.controller
    compensation = law.friction_compensation
    return law.name + (f" + {'paper' if compensation is True else compensation}" if compensation else "")


def moves_rig(request: BaseModel) -> bool:
    """Whether the job moves the physical piston (operators only)."""
    if isinstance(request, TestRequest):
        return request.target == "rig"
    if isinstance(request, CommissionRequest):
        return not request.sim
    return isinstance(request, RunRequest)


def _no_bus_overrides(items: list[str]) -> None:
    for item in items:
        key = item.partition("=")[0].strip()
        if key == "can" or key.startswith("can."):
            raise ConfigError(f"set: {key}: the bus and its nodes belong to the service's rig; no job may change them")


def prepare(request: BaseModel, config_path: Path, workdir: Path) -> Prepared:
    """Validate as the command would; ConfigError (one line naming the key) when it would refuse."""
    assert isinstance(request, _Request)
    _no_bus_overrides(request.set)
    if isinstance(request, RunRequest):
        return _prepare_run(request, config_path)
    if isinstance(request, SimulateRequest):
        config = load_config(config_path, request.set)
        return Prepared("simulate", False, request.model_dump(), config_to_yaml(config), str(config_path),
                        request.max_duration_s, controller=controller_of(config))
    if isinstance(request, TestRequest):
        return _prepare_test(request, config_path, workdir)
    assert isinstance(request, CommissionRequest)
    return _prepare_commission(request, config_path)


def _prepare_run(request: RunRequest, config_path: Path) -> Prepared:
    from rig import build

    duration_s = check_duration(request.duration_s, key="duration_s")
    overrides = list(request.set) + (["trajectory.approach.enabled=false"] if request.no_approach else [])
    config = load_config(config_path, overrides)
    check_run_length(config, duration_s)
    length = build.loop_settings(config, build.trajectory(config), duration_s).duration_s
    limit = request.max_duration_s or length + DURATION_MARGIN_S
    return Prepared("run", True, request.model_dump(), config_to_yaml(config), str(config_path), limit,
                    controller=controller_of(config))


def _prepare_commission(request: CommissionRequest, config_path: Path) -> Prepared:
    from rig.commission.steps import STEPS

    if request.step not in STEPS + ("all",):
        raise ConfigError(f"step {request.step!r}: one of {', '.join(STEPS)} or all")
    config = load_config(config_path, request.set)
    steps = len(STEPS) if request.step == "all" else 1
    limit = request.max_duration_s or steps * COMMISSION_STEP_LIMIT_S
    return Prepared("commission", not request.sim, request.model_dump(), config_to_yaml(config), str(config_path),
                    limit, controller=controller_of(config))


def _prepare_test(request: TestRequest, config_path: Path, workdir: Path) -> Prepared:
    from rig.testplan.plan import expand, validate_plan

    if (request.plan is None) == (request.plan_yaml is None):
        raise ConfigError("plan: give one of plan (a file on the service) or plan_yaml (the plan's text)")
    if request.plan is not None:
        path = (workdir / request.plan).resolve()
        if not path.is_relative_to(workdir.resolve()):
            raise ConfigError(f"plan: {request.plan}: outside the service's working directory")
        try:
            text = path.read_text()
        except OSError as exc:
            raise ConfigError(f"plan: {request.plan}: cannot read ({exc.strerror})") from None
        source, base = request.plan, path.parent
    else:
        text, source, base = request.plan_yaml or "", request.plan_name or "plan_yaml", workdir
    try:
        data = yaml.load(text, Loader=StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError:
        raise ConfigError(f"{source}: is not valid YAML") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a plan is a mapping (name, config, scenarios)")
    # The plan's config is resolved where the plan lives (a file) or in the service's working directory
    # (a text sent over): the child reads an absolute path. A plan without one runs the service's rig.
    config = data.get("config")
    data["config"] = str((base / config).resolve()) if isinstance(config, str) else str(config_path.resolve())
    plan = validate_plan(data, source=source)
    plan_file = workdir / "plan.yaml"   # expand() resolves nothing more: config is absolute now
    overrides = list(request.set)
    if request.target == "rig":
        overrides += _bus_of(config_path)
    cases = expand(plan, plan_file, overrides)
    if request.only:
        cases = [c for c in cases if any(fnmatch.fnmatchcase(c.name, pattern) for pattern in request.only)]
        if not cases:
            raise ConfigError(f"only {' '.join(request.only)}: matches no case of {source}")
    base_config = load_config(data["config"], list(request.set))
    limit = request.max_duration_s
    if limit is None and request.target == "rig":
        limit = sum(_case_length(c) + DURATION_MARGIN_S for c in cases)
    stored = request.model_dump()
    # Real-time cases on the emulator run their loop and emulator at SCHED_FIFO on the rig's CPUs: such a
    # job runs alone, never beside a rig job (whose loop they would delay), as `rig test` runs them.
    stored["_realtime"] = request.target == "emulator" and any(c.realtime for c in cases)
    return Prepared("test", request.target == "rig", stored, config_to_yaml(base_config),
                    data["config"], limit, plan_text=yaml.safe_dump(data, sort_keys=False),
                    cases=[c.name for c in cases], overrides=overrides, controller=controller_of(base_config))


def _case_length(case) -> float:
    from rig.testplan.targets import case_config

    config = case_config(case, "bus")
    return config.trajectory.length_s() + config.trajectory.hold_s


def _bus_of(config_path: Path) -> list[str]:
    """--set items that put a plan's cases on the service's bus and nodes (target rig)."""
    config: RigConfig = load_config(config_path)
    items = [f"can.{key}={yaml.safe_dump(value, default_flow_style=True).strip().removesuffix('...').strip()}"
             for key, value in config.can.bus_kwargs().items()]
    nodes = config.can.nodes.model_dump()
    items += [f"can.nodes.{key}={value}" for key, value in nodes.items() if value is not None]
    return items
