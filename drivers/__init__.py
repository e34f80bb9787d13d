"""CAN protocol (drivers/rig.dbc) and one class per device of the rig."""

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

__all__ = [
    "BusHealth", "BusOpenError", "BusPort", "ControlWord", "DeviceSide", "EStopListener", "EStopReason",
    "EmcyMonitor", "Encoder", "EncoderMeasurement", "FrameIds", "FrameRouter", "FrameSink", "HeartbeatMonitor",
    "HeartbeatProducer", "Measurement", "NmtCommand", "NmtMaster", "NmtState", "NodeIds", "PressureMeasurement",
    "PressureSensors", "CanProtocol", "StatusWord", "SyncProducer", "ValveAmplifier", "ValveStatusMeasurement",
    "bus_load", "frame_bits_worst_case", "layout_bus_load", "open_bus", "send_estop",
]
