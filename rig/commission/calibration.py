"""The calibration file: an overlay in the config's own key names, merged like --set.

`rig commission` merges each step's results into it as the step ends (a later
failure keeps what earlier steps found); `rig run`/`rig simulate --calibration
PATH` merge it over the config before the --set overrides. Its `commissioning:`
section holds the measurements behind the values (noise, residuals, dates,
device identities) and rides into every log with the config.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from rig.config import ConfigError, _deep_merge
from rig.run_log import software_version

HEADER = "# Written by `rig commission`: an overlay over the rig config (same key names), load with --calibration.\n"


def default_path(config_path: str | Path) -> Path:
    """Beside the config: configs/rig.yaml -> configs/rig.calibration.yaml."""
    path = Path(config_path)
    return path.with_name(f"{path.stem}.calibration.yaml")


def read(path: Path) -> dict[str, Any]:
    if not path.exists():
        return {}
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read the calibration ({exc})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a calibration file is a mapping of config sections")
    return data


def merge_step(path: Path, step: str, overlay: dict[str, Any], measurements: dict[str, Any]) -> dict[str, Any]:
    """Merge one step's overlay and its measurements (commissioning.<step>) into the file; returns the whole."""
    current = read(path)
    merged = _deep_merge(current, _plain(overlay))
    commissioning = dict(merged.get("commissioning", {}))
    # Which rig measured it: a later version may measure differently (the overlay keys say nothing).
    commissioning[step] = {**_plain(measurements), "rig_version": software_version()}
    merged["commissioning"] = commissioning
    # A measured profile replaces an older one whole (a merge would keep stale points).
    friction = overlay.get("plant", {}).get("friction", {})
    if "static_profile" in friction:
        merged["plant"]["friction"]["static_profile"] = _plain(friction["static_profile"])
    write(path, merged)
    return merged


def write(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(HEADER + yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=110))
    tmp.replace(path)


def _plain(value: Any) -> Any:
    """numpy scalars and tuples to plain YAML types; what was not measured (None, nan) is left out,
    as the config takes no nulls for numbers and no non-finite numbers anywhere."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items() if _measured(v)}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value if _measured(v)]
    if hasattr(value, "item"):
        return value.item()
    return value


def _measured(value: Any) -> bool:
    if hasattr(value, "item"):
        value = value.item()
    return value is not None and not (isinstance(value, float) and not math.isfinite(value))
