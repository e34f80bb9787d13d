"""A law's own parameters: declared once (controllers.params.param), checked the same from Python and from a config."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from controllers.params import check_params, param, parameters
from controllers.registry import CONTROLLER_NAMES, LAWS, law_named
from rig.config import load_config


@dataclass(frozen=True, slots=True)
class _Example:
    gains: tuple[float, float, float] = (1.0, 2.0, 3.0)     # not a parameter: no param()
    rate: float = param(2.0, gt=0.0, le=10.0, doc="a rate")
    level: float | None = param(None, ge=0.0)

    def __post_init__(self) -> None:
        check_params(self)


def test_only_param_fields_are_parameters_with_their_default_and_bounds() -> None:
    found = parameters(_Example)
    assert [p.name for p in found] == ["rate", "level"]
    assert found[0].default == 2.0 and found[0].bounds.gt == 0.0 and found[0].bounds.le == 10.0
    assert found[1].annotation == float | None


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"rate": 0.0}, "rate: must be greater than 0"),
    ({"rate": 11.0}, "rate: must be less than or equal to 10"),
    ({"rate": math.nan}, "rate: must be a finite number"),
    ({"rate": True}, "rate: must be a number"),
    ({"level": -1.0}, "level: must be greater than or equal to 0"),
])
def test_a_value_out_of_bounds_is_refused_naming_the_parameter(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        _Example(**kwargs)


def test_none_is_allowed_where_the_default_is_none() -> None:
    assert _Example(level=None).level is None and _Example(level=3.0).level == 3.0


@pytest.mark.parametrize("key", list(LAWS))
def test_the_config_section_of_each_law_is_its_parameter_dataclass(key: str) -> None:
    """Same keys, same defaults: the config reads them from the law (one definition)."""
    law = LAWS[key]
    section = getattr(load_config(None).controller, key)
    declared = {p.name: p.default for p in parameters(law.params)} if law.params is not None else {}
    assert section.model_dump() == declared
    if law.params is not None:
        law.params()   # the defaults pass the law's own check


def test_every_law_answers_to_its_key_and_its_names() -> None:
    for key, law in LAWS.items():
        assert law_named(key) is law and all(law_named(name) is law for name in law.names)
        assert key in CONTROLLER_NAMES
    assert law_named("eq99") is None
