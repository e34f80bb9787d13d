"""Where a run's log goes, checked before the run; what a log holds, told after a write failed.

Before: logging.enabled and --no-log decide whether there is a log; the
directory must be a directory we can write (else one line naming
logging.directory or --log); for `rig run` the disk must have room for the
whole run (logs.disk's estimate with its margin), so a full disk refuses the
run before any valve is armed.
After a failed write: the file is read back and the message says what it
holds (how many cycles, up to when), not what we hope it holds.
"""

from __future__ import annotations

from pathlib import Path

from logs.disk import LogTargetError, check_room, estimate_log_bytes, prepare_directory
from logs.mcap_scan import LogError
from rig.config import ConfigError, RigConfig


def wants_log(config: RigConfig, explicit: str | Path | None, no_log: bool) -> bool:
    """--no-log wins; an explicit --log path asks for a log; otherwise logging.enabled decides."""
    if no_log:
        return False
    return explicit is not None or config.logging.enabled


def prepare_log_path(config: RigConfig, mode: str, explicit: str | Path | None) -> Path:
    """The log's path with its directory made and proven writable; ConfigError naming the key otherwise."""
    from rig.run_log import log_path_for

    key = "--log" if explicit is not None else "logging.directory"
    try:
        if explicit is not None:
            target = Path(explicit)
            if target.is_dir():
                raise LogTargetError(f"{target} is a directory; name the log file, e.g. {target / 'run.mcap'}")
            prepare_directory(target.parent)
        else:
            prepare_directory(config.logging.directory)
        return log_path_for(config, mode, explicit)
    except LogTargetError as exc:
        raise ConfigError(f"{key}: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{key}: {exc.strerror or exc}") from None


def frames_per_cycle(config: RigConfig) -> int:
    """CAN frames a cycle logs: SYNC, encoder, pressures, and per valve its setpoint and status."""
    valves = 2 if config.plant.valve.layout == "two_three_port" else 1
    return 3 + 2 * valves


def check_room_for_run(config: RigConfig, path: Path, duration_s: float) -> None:
    """ConfigError (before arming) when the log's disk cannot hold the whole run."""
    estimate = estimate_log_bytes(duration_s, config.loop.period_s, frames_per_cycle(config))
    try:
        check_room(path.parent, estimate, config.loop.period_s)
    except LogTargetError as exc:
        raise ConfigError(f"log disk: {exc}") from None


def what_the_log_holds(path: Path) -> str:
    """One line on what a log whose writing failed still holds, read back from the file."""
    from logs.reader import read_run

    if not path.exists():
        return "the log was not kept (nothing of the run reached the disk)"
    try:
        run = read_run(path)
    except LogError:
        return f"the file holds nothing readable of the run ({path.stat().st_size} bytes)"
    if run.n_cycles == 0:
        return "the file holds the run's header but no cycle"
    t = run.cycles["t_s"]
    return (f"the file holds {run.n_cycles} cycles (t {t[0]:.3f} to {t[-1]:.3f} s), readable with `rig report`; "
            "the cycles after that were not logged")
