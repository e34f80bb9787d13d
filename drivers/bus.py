"""Opening a bus over python-can's own configuration, and the port devices talk through."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import can

from drivers.health import BusHealth

FrameSink = Callable[[can.Message], object]


class BusOpenError(ValueError):
    """The bus could not be opened; the message is one line naming interface, channel and reason."""


def open_bus(can_settings: Mapping[str, Any] | None = None) -> can.BusABC:
    """Open a python-can bus from python-can's own keywords (interface, channel, bitrate, ...).

    Keys left out (or None) are resolved by python-can itself: can.rc, the
    CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE environment variables, then
    ~/.canrc or /etc/can.conf (can.util.load_config). Every other key is passed
    to the backend unchanged, so socketcan, pcan, kvaser, slcan, udp_multicast
    and virtual all open by configuration alone.
    """
    kwargs = {key: value for key, value in dict(can_settings or {}).items() if value is not None}
    if "bustype" in kwargs:
        raise BusOpenError("can.bustype is python-can's old name: use can.interface")
    try:
        return can.Bus(**kwargs)
    except Exception as error:  # backends raise anything from ImportError to usb errors; all mean "cannot open"
        raise BusOpenError(_open_error_line(kwargs, error)) from None


def _open_error_line(kwargs: Mapping[str, Any], error: BaseException) -> str:
    resolved: Mapping[str, Any]
    try:
        resolved = can.util.load_config(config=dict(kwargs))
    except Exception:  # the same bad interface name fails here too; show what was given
        resolved = dict(kwargs)
    interface, channel = resolved.get("interface"), resolved.get("channel")
    if interface is None:
        return (
            "cannot open CAN bus: no interface configured "
            "(set can.interface in the rig config, CAN_INTERFACE, or a python-can config file)"
        )
    reason = " ".join(str(error).split()) or type(error).__name__
    return f"cannot open CAN bus interface={interface!r} channel={channel!r}: {reason}"


def accept_only(bus: can.BusABC, ids: Iterable[int], masked: Iterable[tuple[int, int]] = ()) -> None:
    """Receive only these standard ids (and the (can_id, can_mask) groups in `masked`): python-can's
    can_filters, kernel filters on SocketCAN (foreign traffic never reaches the process), checked
    before decoding elsewhere."""
    filters: list[can.typechecking.CanFilter] = [{"can_id": i, "can_mask": 0x7FF, "extended": False}
                                                 for i in sorted(set(ids))]
    filters += [{"can_id": i, "can_mask": mask, "extended": False} for i, mask in masked]
    bus.set_filters(filters)


class BusPort:
    """send/recv over a bus, dropping the frames this node sent itself.

    Transports differ: udp_multicast loops every datagram back unmarked (its
    receive_own_messages cannot be switched off), socketcan marks every locally
    created frame is_rx=False, ours or not. Dropping the ids this node transmits
    works on all of them.
    Errors never leave send/recv: they are counted in `health`.
    """

    def __init__(self, bus: can.BusABC, own_ids: Iterable[int] = (), health: BusHealth | None = None,
                 accept_ids: Iterable[int] | None = None, accept_masked: Iterable[tuple[int, int]] = ()) -> None:
        self.bus = bus
        self.own_ids = frozenset(own_ids)
        self.health = health if health is not None else BusHealth()
        if accept_ids is not None:
            accept_only(bus, accept_ids, accept_masked)

    def send(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg)
        except (can.CanError, OSError, ValueError) as error:  # e.g. ENOBUFS: tx queue full
            self.health.send_errors += 1
            self.health.last_error = f"send {msg.arbitration_id:#x}: {error}"
            return False
        return True

    __call__ = send  # a BusPort is a FrameSink

    def recv(self, timeout: float | None = 0.0) -> can.Message | None:
        """The next frame from another node within timeout seconds (None: none came)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                msg = self.bus.recv(remaining)
            except (can.CanError, OSError, ValueError) as error:
                self.health.receive_errors += 1
                self.health.last_error = f"recv: {error}"
                return None
            if msg is None:
                return None
            if not self.is_own(msg):
                return msg
            self.health.own_filtered += 1  # and read on: what is queued behind it may be ours to take

    def is_own(self, msg: can.Message) -> bool:
        # By id alone: python-can's socketcan marks every frame created on this host
        # is_rx=False (MSG_DONTROUTE), other processes' frames included, so is_rx
        # cannot tell our echoes from a local peer's frames on vcan.
        return not msg.is_error_frame and not msg.is_extended_id and msg.arbitration_id in self.own_ids

    def close(self) -> None:
        self.bus.shutdown()
