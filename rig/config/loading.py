"""Reading a config: bounded YAML (no key twice, no alias bomb), the calibration overlay, --set overrides.

What comes out is the raw tree of plain values; `rig.config.schema` validates it.
"""

from __future__ import annotations

import copy
import re
from pathlib import Path
from typing import Any

import yaml

from rig.config.validation import ConfigError

# Largest config file read, and most values it may expand to (an alias bomb expands to billions).
MAX_CONFIG_BYTES = 1 << 20
MAX_CONFIG_VALUES = 100_000


def read_raw(path: str | Path | None, overrides: list[str] | None = None,
             calibration: str | Path | None = None) -> dict[str, Any]:
    """The config file's tree (empty when path is None), the calibration overlay merged over it, then --set."""
    raw: dict[str, Any] = {}
    if path is not None:
        raw = _read_yaml(Path(path))
    if calibration is not None:
        raw = _deep_merge(raw, _read_yaml(Path(calibration)))
    for item in overrides or []:
        _apply_override(raw, item)
    return raw


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that refuses a key given twice in one mapping (PyYAML keeps the last silently)."""


def _no_duplicates(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
    seen: dict[Any, int] = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        try:
            first = seen.get(key)
        except TypeError:
            raise yaml.constructor.ConstructorError(None, None, f"unhashable key {key!r}", key_node.start_mark) from None
        if first is not None:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r} (first at line {first + 1})", key_node.start_mark)
        seen[key] = key_node.start_mark.line
    return loader.construct_mapping(node, deep=deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _no_duplicates)
# YAML 1.2 floats: PyYAML (YAML 1.1) reads 1e-3 as the text '1e-3' because it lacks a dot.
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"), list("-+0123456789"))
# Test plans and `rig sweep --matrix` read YAML the way configs do (1e-5 a number, no key twice).
StrictLoader = _StrictLoader


def _read_bounded(path: Path) -> bytes:
    try:
        if path.is_dir():
            raise ConfigError(f"{path}: is a directory, not a config file")
        with open(path, "rb") as stream:
            data = stream.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config ({exc.strerror or exc})") from None
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{path}: config larger than {MAX_CONFIG_BYTES >> 10} KiB; not a rig config")
    return data


def _read_yaml(path: Path) -> dict[str, Any]:
    data = _read_bounded(path)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {data[exc.start]:#04x} at offset {exc.start}); "
                          "not a YAML config") from None
    tree = _parse_yaml(text, str(path))
    if tree is None:
        raise ConfigError(f"{path}: the config is empty (no sections); write the sections to change, "
                          "e.g. copy configs/paper.yaml")
    if not isinstance(tree, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of sections (got {type(tree).__name__})")
    return tree


def _parse_yaml(text: str, where: str) -> Any:
    try:
        tree = yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" line {mark.line + 1}:" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{where}:{line} not valid YAML ({problem})") from None
    except RecursionError:
        raise ConfigError(f"{where}: nested too deeply to be a rig config") from None
    _count_values(tree, where)
    return tree


def _count_values(tree: Any, where: str) -> None:
    """Refuse a tree that expands past MAX_CONFIG_VALUES (aliases repeat nodes without copying them)."""
    count = 0
    stack = [tree]
    while stack:
        node = stack.pop()
        count += 1
        if count > MAX_CONFIG_VALUES:
            raise ConfigError(f"{where}: expands to more than {MAX_CONFIG_VALUES} values (YAML aliases?); "
                              "not a rig config")
        if isinstance(node, dict):
            stack.extend(node.values())
        elif isinstance(node, list):
            stack.extend(node)


def _apply_override(raw: dict[str, Any], item: str) -> None:
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. controller.name=eq19")
    parts = key.split(".")
    if not all(re.fullmatch(r"\w+", part) for part in parts):
        raise ConfigError(f"--set {key}: a key is dot-separated names, e.g. plant.mass_kg")
    try:
        value = _parse_yaml(text, f"--set {key}") if text.strip() else text
    except ConfigError:
        value = text
    node = raw
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"--set {key}: {part} is not a section")
        node = child
    node[parts[-1]] = value


def _deep_merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out

