"""The safety-widening policy: a safety limit's ordinary bound, and `safety.widen` to go past it.

A safety limit has hard bounds (a value past them is refused outright) and an ordinary bound:
past it the limit would only trip on a wrecked rig, so the key must be named in ``safety.widen``
(every run logs that). The ordinary bound sits on the field (``safety_limit(ordinary_le=...)``)
or, when it depends on other sections, in a row of `CROSS_ORDINARY`.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, Field

if TYPE_CHECKING:
    from rig.config.schema import RigConfig


def safety_limit(default: Any, *, ordinary_le: float | None = None, ordinary_ge: float | None = None,
                 **bounds: Any) -> Any:
    """A safety key: hard bounds (a value past them is refused) and an ordinary bound (past it: safety.widen)."""
    extra: dict[str, Any] = {k: v for k, v in (("ordinary_le", ordinary_le), ("ordinary_ge", ordinary_ge)) if v is not None}
    return Field(default, json_schema_extra=extra or None, **bounds)


@dataclass(frozen=True, slots=True)
class CrossOrdinary:
    """An ordinary bound of a safety key that depends on other sections."""

    key: str                                     # under safety.
    within: Callable[[RigConfig], bool]
    says: Callable[[RigConfig], str]             # what the bound is, for the message


CROSS_ORDINARY: tuple[CrossOrdinary, ...] = (
    CrossOrdinary("following_error_m", lambda c: c.safety.following_error_m <= 0.5 * _span(c.safety.soft_limits_m),
                  lambda c: f"at most half the soft-limit span ({0.5 * _span(c.safety.soft_limits_m):g} m)"),
    CrossOrdinary("stale_cycles", lambda c: c.safety.stale_cycles * c.loop.period_s <= 0.2,
                  lambda c: f"at most 0.2 s of loop.period_s ({int(0.2 / c.loop.period_s)} cycles)"),
    CrossOrdinary("pressure_range_pa", lambda c: c.safety.pressure_range_pa[0] > 0
                  and c.safety.pressure_range_pa[1] <= 3 * c.plant.supply_pa,
                  lambda c: f"low above 0 Pa and high at most 3 x plant.supply_pa ({3 * c.plant.supply_pa:g} Pa)"),
)


def _span(limits: tuple[float, float]) -> float:
    return limits[1] - limits[0]


def widenable_keys(safety: type[BaseModel]) -> set[str]:
    """The safety keys with an ordinary bound: those `safety.widen` may name."""
    fields = safety.model_fields
    marked = {n for n, f in fields.items() if isinstance(f.json_schema_extra, dict) and f.json_schema_extra}
    return marked | {row.key for row in CROSS_ORDINARY}


def check_widen_names(safety: BaseModel, widen: list[str]) -> None:
    """Every name in safety.widen is a key with an ordinary bound (else ValueError "widen: ...")."""
    widenable = widenable_keys(type(safety))
    for name in widen:
        if name not in widenable:
            hint = difflib.get_close_matches(name, sorted(widenable), n=1)
            raise ValueError(f"widen: {name!r} is not a safety key with an ordinary bound; "
                             + (f"did you mean {hint[0]!r}?" if hint else f"one of {', '.join(sorted(widenable))}"))


def check_field_ordinary(safety: BaseModel, widen: list[str]) -> None:
    """Each safety key past the ordinary bound on its field is named in safety.widen."""
    for name, field in type(safety).model_fields.items():
        extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
        value = getattr(safety, name)
        beyond = (("ordinary_le" in extra and value > extra["ordinary_le"])
                  or ("ordinary_ge" in extra and value < extra["ordinary_ge"]))
        if beyond and name not in widen:
            bound = extra.get("ordinary_le", extra.get("ordinary_ge"))
            side = "above" if "ordinary_le" in extra and value > extra["ordinary_le"] else "below"
            raise ValueError(f"{name}: {value:g} is {side} its ordinary bound {bound:g}, where the limit would "
                             f"hardly ever trip; to allow it, name it: safety.widen=[{name}]")


def check_cross_ordinary(config: RigConfig) -> None:
    """Each safety key past an ordinary bound of CROSS_ORDINARY is named in safety.widen."""
    for row in CROSS_ORDINARY:
        if not row.within(config) and row.key not in config.safety.widen:
            raise ValueError(f"safety.{row.key}: {getattr(config.safety, row.key)} is beyond its ordinary bound "
                             f"({row.says(config)}); to allow it, name it: safety.widen=[{row.key}]")
