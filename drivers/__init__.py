"""CAN protocol (drivers/rig.dbc) and one class per device of the rig.

The names below are imported when first asked for (`from drivers import Encoder`): importing one
light module of the package (drivers.catalogue, read by the config) does not load python-can and
cantools.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from drivers.bus import BusOpenError, BusPort, FrameSink, open_bus
    from drivers.device_side import DeviceSide
    from drivers.devices import (
        EmcyMonitor,
        Encoder,
        EncoderMeasurement,
        EStopListener,
        HeartbeatMonitor,
        HeartbeatProducer,
        Measurement,
        NmtMaster,
        PressureMeasurement,
        PressureSensors,
        SyncProducer,
        ValveAmplifier,
        ValveStatusMeasurement,
        send_estop,
    )
    from drivers.health import BusHealth
    from drivers.protocol import (
        CanProtocol,
        ControlWord,
        EStopReason,
        FrameIds,
        NmtCommand,
        NmtState,
        NodeIds,
        StatusWord,
        bus_load,
        frame_bits_worst_case,
        layout_bus_load,
    )
    from drivers.router import FrameRouter

_HOME = {
    "BusOpenError": "bus", "BusPort": "bus", "FrameSink": "bus", "open_bus": "bus",
    "DeviceSide": "device_side", "BusHealth": "health", "FrameRouter": "router",
    **dict.fromkeys(("EmcyMonitor", "Encoder", "EncoderMeasurement", "EStopListener", "HeartbeatMonitor",
                     "HeartbeatProducer", "Measurement", "NmtMaster", "PressureMeasurement", "PressureSensors",
                     "SyncProducer", "ValveAmplifier", "ValveStatusMeasurement", "send_estop"), "devices"),
    **dict.fromkeys(("CanProtocol", "ControlWord", "EStopReason", "FrameIds", "NmtCommand", "NmtState", "NodeIds",
                     "StatusWord", "bus_load", "frame_bits_worst_case", "layout_bus_load"), "protocol"),
}


def __getattr__(name: str) -> Any:
    if name not in _HOME:
        raise AttributeError(f"module 'drivers' has no attribute {name!r}")
    return getattr(importlib.import_module(f"drivers.{_HOME[name]}"), name)


__all__ = [
    "BusHealth", "BusOpenError", "BusPort", "ControlWord", "DeviceSide", "EStopListener", "EStopReason",
    "EmcyMonitor", "Encoder", "EncoderMeasurement", "FrameIds", "FrameRouter", "FrameSink", "HeartbeatMonitor",
    "HeartbeatProducer", "Measurement", "NmtCommand", "NmtMaster", "NmtState", "NodeIds", "PressureMeasurement",
    "PressureSensors", "CanProtocol", "StatusWord", "SyncProducer", "ValveAmplifier", "ValveStatusMeasurement",
    "bus_load", "frame_bits_worst_case", "layout_bus_load", "open_bus", "send_estop",
]
