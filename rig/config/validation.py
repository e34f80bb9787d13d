"""How a config key is checked, from its declaration alone; and the one-line error that names it.

A section is a `_Section` (pydantic, frozen, unknown keys refused). A new key gets these checks by
being declared with its annotation and bounds:
- every float is finite (`_Section` sets allow_inf_nan=False); a key that may be
  infinite says so with ``Field(allow_inf_nan=True)``;
- booleans are booleans and numbers are never booleans (`_Section._kinds`,
  from the field's annotation);
- physical bounds sit on the field (``Field(gt=..., le=...)``); bounds between
  keys sit in the section's model validator;
- numbers inside free-form sections (``emulator.plant``, trajectory segments)
  are checked by their unit suffix: a key ending in ``_m``, ``_s``, ``_pa``...
  must hold a finite number.
`_validate` turns pydantic's errors into `ConfigError`: one line naming the key, with a
"did you mean" for a typo.
"""

from __future__ import annotations

import difflib
import math
import re
import types
from typing import Annotated, Any, Union, get_args, get_origin

from pydantic import BaseModel, ConfigDict, ValidationError, ValidationInfo, field_validator


class ConfigError(ValueError):
    """A config the user wrote is wrong; the message is one line naming the key."""



# A key in a free-form section whose name ends in a unit holds a number.
_UNIT_SUFFIX = re.compile(r"_(m|s|pa|kg|k|n|mps|mps2|nspm|hz|rad_s|m2|jpkgk)$")


def _kind_error(value: Any, annotation: Any) -> str | None:
    """Why `value` has the wrong kind for `annotation` (bool for a number, text for a flag...), else None."""
    if value is None or annotation is Any:
        return None
    origin = get_origin(annotation)
    if origin is Annotated:
        return _kind_error(value, get_args(annotation)[0])
    if origin in (Union, types.UnionType):
        errors = [_kind_error(value, arg) for arg in get_args(annotation) if arg is not type(None)]
        return None if any(error is None for error in errors) else errors[0]
    if annotation is bool:
        return None if isinstance(value, bool) else f"must be true or false (got {value!r})"
    if isinstance(value, bool):
        if annotation in (int, float):
            return f"must be a number, not {str(value).lower()}"
        if annotation is str:
            return f"must be text, not {str(value).lower()}"
        return None
    if origin in (list, tuple) and isinstance(value, (list, tuple)):
        args = get_args(annotation)
        for index, item in enumerate(value):
            if origin is list or (len(args) == 2 and args[1] is Ellipsis):
                item_type = args[0] if args else Any
            else:
                item_type = args[index] if index < len(args) else Any
            error = _kind_error(item, item_type)
            if error:
                return f"{index}.{error}" if re.match(r"[\w.]+: ", error) else f"item {index} {error}"
        return None
    if origin is dict and isinstance(value, dict):
        return _free_form_error(value)
    return None


def _free_form_error(tree: Any, path: str = "") -> str | None:
    """Numbers in a free-form mapping: unit-named keys hold finite numbers; no NaN or inf anywhere."""
    if isinstance(tree, dict):
        for key, value in tree.items():
            where = f"{path}{key}"
            if isinstance(key, str) and _UNIT_SUFFIX.search(key) and not isinstance(value, (dict, list)):
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    return f"{where}: must be a plain number in the unit its name says (got {value!r})"
            error = _free_form_error(value, f"{where}.")
            if error:
                return error
    elif isinstance(tree, list):
        for index, item in enumerate(tree):
            error = _free_form_error(item, f"{path}{index}.")
            if error:
                return error
    elif isinstance(tree, float) and not math.isfinite(tree):
        return f"{path.rstrip('.') or 'value'}: must be a finite number (got {tree!r})"
    return None


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _kinds(cls, value: Any, info: ValidationInfo) -> Any:
        field = cls.model_fields.get(info.field_name or "")
        if field is not None:
            error = _kind_error(value, field.annotation)
            if error:
                raise ValueError(error)
        return value



def _validate(model: type[BaseModel], raw: dict[str, Any], prefix: str = "") -> Any:
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(_one_line(exc, model, prefix)) from None
    except RecursionError:
        raise ConfigError(f"{prefix or 'config'}: nested too deeply to be a rig config") from None


def _one_line(exc: ValidationError, model: type[BaseModel], prefix: str) -> str:
    error = exc.errors()[0]
    loc = [str(part) for part in error["loc"]]
    key = ".".join(([prefix] if prefix else []) + loc) or prefix or "config"
    if error["type"] == "extra_forbidden":
        said = _section_hint(model, loc)
        if said:
            return f"{key}: unknown key; {said}"
        hint = _close_key(model, loc)
        return f"{key}: unknown key" + (f" (did you mean {hint}?)" if hint else "")
    message = error["msg"].removeprefix("Value error, ")
    if error["type"] == "value_error":
        # Model-level checks name their own sub-key first: "poles: must be ...".
        sub_key, sep, rest = message.partition(": ")
        if sep and re.fullmatch(r"[\w.]+", sub_key):
            return f"{'.'.join(([prefix] if prefix else []) + loc + [sub_key])}: {rest}"
    value = error.get("input")
    if error["type"].endswith("_parsing") and error["type"] not in ("bool_parsing",) and isinstance(value, str) \
            and any(c.isalpha() for c in value):
        message += "; write a plain number in the unit the key names (SI)"
    if error["type"] == "finite_number":
        message += "; this key takes no inf or nan"
    if error["type"] == "literal_error" and isinstance(value, str):
        choices = re.findall(r"'([^']*)'", error.get("ctx", {}).get("expected", ""))
        normal = {c.lower().replace("-", "_"): c for c in choices}.get(value.strip().lower().replace("-", "_"))
        match = [normal] if normal else difflib.get_close_matches(value, choices, n=1)
        if match:
            message += f" (did you mean {match[0]!r}?)"
    shown = "" if error["type"] in ("value_error", "missing") or isinstance(value, dict) else f" (got {_short(value)})"
    return f"{key}: {message}{shown}"


def _short(value: Any) -> str:
    text = repr(value).replace("\n", " ")
    return text if len(text) <= 80 else text[:77] + "..."


def _close_key(model: type[BaseModel], loc: list[str]) -> str | None:
    """Suggest the nearest valid key for a typo, walking the model along loc."""
    current: Any = model
    for part in loc[:-1]:
        field = getattr(current, "model_fields", {}).get(part)
        if field is None or not isinstance(field.annotation, type) or not issubclass(field.annotation, BaseModel):
            return None
        current = field.annotation
    names = list(getattr(current, "model_fields", {}))
    match = difflib.get_close_matches(loc[-1], names, n=1)
    return ".".join(loc[:-1] + [match[0]]) if match else None


def _section_hint(model: type[BaseModel], loc: list[str]) -> str | None:
    """What a section along loc says about an unknown key below it (its classmethod
    ``unknown_key_hint(where, rest)``; e.g. the controller names the law a parameter belongs to)."""
    current: Any = model
    for depth, part in enumerate(loc):
        hint = getattr(current, "unknown_key_hint", None)
        if hint is not None:
            said = hint(".".join(loc[:depth]), loc[depth:])
            if said:
                return str(said)
        field = getattr(current, "model_fields", {}).get(part)
        if field is None or not isinstance(field.annotation, type) or not issubclass(field.annotation, BaseModel):
            return None
        current = field.annotation
    return None
