"""Routing received frames by id to the devices; bad frames are counted, not raised."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from typing import Protocol

import can

from drivers.bus import BusPort
from drivers.codec import MessageCodec, Values
from drivers.health import BusHealth
from drivers.protocol import CanProtocol

Handler = Callable[[Values, can.Message], None]


class Device(Protocol):
    """Anything that takes decoded frames: maps frame id -> handler."""

    def subscriptions(self) -> Mapping[int, Handler]: ...


class FrameRouter:
    """Decode each frame once and hand the values to every subscriber of its id.

    Unknown ids, wrong DLC, values outside the DBC's [min|max], remote and error
    frames are counted in `health` (with the last offending id) and dropped: a
    device never sees a value the DBC calls impossible, so it goes stale instead.
    `tap`, when set, sees every received frame first (the raw-frame log).
    """

    def __init__(self, protocol: CanProtocol, health: BusHealth | None = None) -> None:
        self.protocol = protocol
        self.health = health if health is not None else BusHealth()
        self.tap: Callable[[can.Message], None] | None = None
        self._routes: dict[int, tuple[MessageCodec, list[Handler]]] = {}
        self._without_counter: set[int] = set()

    def attach(self, *devices: Device) -> None:
        for device in devices:
            for frame_id, handler in device.subscriptions().items():
                self.subscribe(frame_id, handler)

    def subscribe(self, frame_id: int, handler: Handler) -> None:
        codec = self.protocol.codec_for_id(frame_id)
        if codec is None:
            raise ValueError(f"frame id {frame_id:#x} is not in the protocol")
        self._routes.setdefault(frame_id, (codec, []))[1].append(handler)

    def accept_without_counter(self, frame_id: int) -> None:
        """Also take this TPDO one byte short: a catalogue device that does not map the SYNC-counter
        byte (the DBC's last byte, SyncCounter) sends the frame without it; it decodes as counter 0."""
        codec = self.protocol.codec_for_id(frame_id)
        if codec is None:
            raise ValueError(f"frame id {frame_id:#x} is not in the protocol")
        last = codec.signals[-1]
        if last.name != "SyncCounter" or last.start_bit != 8 * (codec.length - 1) or last.length != 8:
            raise ValueError(f"{codec.name}: its last byte is not the SyncCounter, so it cannot be left out")
        self._without_counter.add(frame_id)

    def dispatch(self, msg: can.Message) -> bool:
        """Route one frame; True when it was a good frame of ours."""
        if self.tap is not None:
            self.tap(msg)
        health = self.health
        if msg.is_error_frame:
            health.error_frames += 1
            return False
        if msg.is_remote_frame:
            health.remote_frames += 1
            return False
        frame_id = msg.arbitration_id
        route = None if msg.is_extended_id else self._routes.get(frame_id)
        codec = route[0] if route is not None else self._known_codec(msg)
        if codec is None:
            health.unknown_id += 1
            health.last_unknown_id = frame_id
            return False
        data = msg.data
        if len(data) != codec.length:
            if len(data) == codec.length - 1 and frame_id in self._without_counter:
                data = data + b"\0"   # a bytearray, as python-can gives it
            else:
                health.wrong_dlc += 1
                health.last_wrong_dlc_id = frame_id
                return False
        values = codec.decode(data)
        bad = codec.first_out_of_range(values)
        if bad >= 0:
            health.out_of_range += 1
            health.last_out_of_range_id = frame_id
            health.last_out_of_range_signal = f"{codec.name}.{codec.signal_names[bad]}"
            return False
        health.frames_ok += 1
        if route is not None:
            for handler in route[1]:
                handler(values, msg)
        return True

    def _known_codec(self, msg: can.Message) -> MessageCodec | None:
        """A frame of the protocol nobody subscribed to is still checked (and then ignored)."""
        return None if msg.is_extended_id else self.protocol.codec_for_id(msg.arbitration_id)

    def poll(self, port: BusPort, limit: int = 1000) -> int:
        """Dispatch every frame already queued (no waiting); returns how many were read."""
        count = 0
        while count < limit:
            msg = port.recv(0.0)
            if msg is None:
                break
            self.dispatch(msg)
            count += 1
        return count

    def receive_until(
        self, port: BusPort, deadline_s: float, done: Callable[[], bool] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> int:
        """Dispatch frames until done() holds or the clock reaches deadline_s; returns frames read.

        The loop's step 2: done = lambda: encoder.fresh(c) and pressures.fresh(c).
        """
        count = 0
        while done is None or not done():
            remaining = deadline_s - clock()
            if remaining <= 0.0:
                break
            msg = port.recv(remaining)
            if msg is None:
                break
            self.dispatch(msg)
            count += 1
        return count

    def subscribed_ids(self) -> Iterable[int]:
        return self._routes.keys()
