"""Where a run's MCAP log goes and what it carries (config, calibration, version)."""

from __future__ import annotations

import datetime as dt
import subprocess
from importlib import metadata
from pathlib import Path

from logs.writer import open_log_writer
from rig.config import RigConfig, config_to_yaml


def software_version() -> str:
    """The version a log records: the installed package's (setuptools-scm: the last tag, the commits
    past it and the commit, as of the install); a source tree never installed asks git instead."""
    try:
        return metadata.version("pneumatic-hil-rig")
    except metadata.PackageNotFoundError:
        pass
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=Path(__file__).resolve().parent, timeout=2).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return f"unknown+g{commit}" if commit else "unknown"


def log_path_for(config: RigConfig, mode: str, explicit: str | Path | None) -> Path:
    if explicit is not None:
        path = Path(explicit)
    else:
        stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
        name = config.logging.name or f"{stamp}-{mode}-{config.controller.name}"
        path = Path(config.logging.directory) / f"{name}.mcap"
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def calibration_record(config: RigConfig) -> dict:
    """What the log carries as its calibration: the rig-side section and the commissioning measurements."""
    return {**config.calibration.model_dump(), "commissioning": config.commissioning}


def open_run_log(config: RigConfig, path: Path, mode: str, in_process: bool):
    return open_log_writer(
        path, config_to_yaml(config), calibration_record(config), software_version(),
        {"mode": mode, "controller": config.controller.name, "layout": config.plant.valve.layout},
        in_process=in_process,
    )
