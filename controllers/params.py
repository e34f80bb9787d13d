"""A law's own parameters: declared once on its parameter dataclass, with default and bounds.

A field made with `param(default, gt=..., le=...)` is a parameter a rig config may set
(``controller.<law>.<field>``: rig.config builds the config section from these fields, so the
default and the bounds are written here only). `check_params` enforces the same bounds for a
law built directly from Python. Fields made otherwise (the gains, derived from the poles) are
the builder's to fill and are not config keys.

A frozen dataclass rather than a pydantic model: the controllers stay pure Python (nothing but
the standard library and pneumatics), and the one declaration serves both the library and the
config.
"""

from __future__ import annotations

import math
from dataclasses import Field, dataclass, field, fields
from typing import Any, get_type_hints

_BOUNDS = "controllers.params.bounds"


@dataclass(frozen=True, slots=True)
class Bounds:
    """Bounds of a number (None: no bound on that side); a None value is allowed when the default is None."""

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    doc: str = ""

    def error(self, value: Any) -> str | None:
        """Why value breaks these bounds (phrased as rig.config phrases it), else None."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"must be a number (got {value!r})"
        if not math.isfinite(value):
            return f"must be a finite number (got {value!r})"
        for limit, holds, words in ((self.gt, lambda v, b: v > b, "greater than"),
                                    (self.ge, lambda v, b: v >= b, "greater than or equal to"),
                                    (self.lt, lambda v, b: v < b, "less than"),
                                    (self.le, lambda v, b: v <= b, "less than or equal to")):
            if limit is not None and not holds(value, limit):
                return f"must be {words} {limit:g} (got {value!r})"
        return None


def param(default: float | None, *, gt: float | None = None, ge: float | None = None, lt: float | None = None,
          le: float | None = None, doc: str = "") -> Any:
    """A law parameter with its default and bounds (a dataclass field; rig config: controller.<law>.<name>)."""
    return field(default=default, metadata={_BOUNDS: Bounds(gt, ge, lt, le, doc)})


@dataclass(frozen=True, slots=True)
class Parameter:
    """One settable parameter of a law, as rig.config reads it."""

    name: str
    annotation: Any
    default: Any
    bounds: Bounds


def parameters(cls: type) -> tuple[Parameter, ...]:
    """The settable parameters of a law's parameter dataclass, in declaration order."""
    hints = get_type_hints(cls)
    return tuple(Parameter(f.name, hints[f.name], f.default, f.metadata[_BOUNDS])
                 for f in fields(cls) if _BOUNDS in f.metadata)


def check_params(params: Any) -> None:
    """Each settable parameter within its bounds (None allowed where the default is None); ValueError naming it."""
    for f in fields(params):
        bounds = f.metadata.get(_BOUNDS)
        value = getattr(params, f.name)
        if bounds is None or (value is None and _optional(f)):
            continue
        error = bounds.error(value)
        if error:
            raise ValueError(f"{f.name}: {error}")


def _optional(f: Field[Any]) -> bool:
    return f.default is None
