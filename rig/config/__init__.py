"""Configuration: YAML in, typed and validated objects out (`load_config`).

The package's parts, each one concern:
- `rig.config.validation`: how a key is checked from its declaration, the one-line `ConfigError`;
- `rig.config.schema`: the sections (pydantic models), every key's default and bounds;
- `rig.config.widening`: the safety-widening policy (ordinary bounds, ``safety.widen``);
- `rig.config.loading`: bounded YAML reading, the calibration overlay, --set overrides.
Import from `rig.config`: the names below are its public face.
"""

from rig.config.loading import MAX_CONFIG_BYTES, MAX_CONFIG_VALUES, StrictLoader, _deep_merge
from rig.config.schema import (
    ARM_TIMEOUT_S,
    CAN_TIME_MAX_S,
    CAN_TIME_MIN_S,
    MAX_RUN_CYCLES,
    MAX_RUN_S,
    PRESSURE_RANGE_MARGIN_PA,
    Approach,
    Calibration,
    Can,
    Controller,
    ControllerCommon,
    Device,
    Devices,
    Emulator,
    Estimator,
    Faults,
    Friction,
    InitialState,
    Logging,
    Loop,
    Nodes,
    Observer,
    Plant,
    Realtime,
    RigConfig,
    Safety,
    Sensors,
    Simulate,
    Trajectory,
    Valve,
    check_duration,
    check_run_length,
    config_to_yaml,
    load_config,
)
from rig.config.validation import ConfigError, _validate
from rig.config.widening import CROSS_ORDINARY, CrossOrdinary, safety_limit

__all__ = [
    "ARM_TIMEOUT_S", "CAN_TIME_MAX_S", "CAN_TIME_MIN_S", "CROSS_ORDINARY", "MAX_CONFIG_BYTES", "MAX_CONFIG_VALUES",
    "MAX_RUN_CYCLES", "MAX_RUN_S", "PRESSURE_RANGE_MARGIN_PA",
    "Approach", "Calibration", "Can", "ConfigError", "Controller", "ControllerCommon", "CrossOrdinary", "Device", "Devices", "Emulator",
    "Estimator", "Faults", "Friction", "InitialState", "Logging", "Loop", "Nodes", "Observer", "Plant",
    "Realtime", "RigConfig", "Safety", "Sensors", "Simulate", "StrictLoader", "Trajectory", "Valve",
    "_deep_merge", "_validate", "check_duration", "check_run_length", "config_to_yaml", "load_config",
    "safety_limit",
]
