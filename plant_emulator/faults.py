"""Fault injection for the emulator node: what goes wrong, and when.

No bus and no physics here: the node asks this object whether to drop a frame,
how long to hold it back, how much extra noise to add, and which timed faults
(stuck encoder, stuck valve, heartbeat silence, bus-off) are due and how much babble. Every random draw
comes from one seeded generator, so a faulty run repeats exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

BUS_OFF_DEVICES = ("encoder", "pressures", "valve_a", "valve_b")
BABBLING_IDS = (0x002, 0x07F)      # above NMT (0x000) and the e-stop (0x001), below SYNC (0x080)
MAX_BABBLING_RATE_HZ = 20_000.0    # more than a 1 Mbit/s bus carries (~7,400 eight-byte frames a second)
BABBLE_BURST_S = 0.01              # real time, after a stall: at most this much of the babble at once, the rest is lost


@dataclass(frozen=True, slots=True)
class FaultParams:
    """Faults to inject (times in seconds of model time, from the rig's arming on; None = never).

    drop_rate: probability that each sensor frame (encoder, pressures, valve status) is not sent.
    drop_after_s: the drops start then (0: from the first SYNC, before the rig arms).
    latency_s: every sensor frame leaves this long after its SYNC was handled.
    latency_after_s: the latency starts then (0: from the first SYNC).
    stuck_encoder_after_s: the encoder repeats its last count from then on.
    noisy_pressure_pa: extra Gaussian noise (std) on every pressure reading.
    stuck_valve_after_s: every valve spool freezes where it is.
    heartbeat_silence_after_s: the devices stop sending heartbeats (PDOs go on).
    reversed_valve: the valve is wired the other way round (A and B swapped): the
        spool moves opposite to every setpoint (a commissioning error to catch).
    bus_off_after_s: the device `bus_off_device` goes bus-off: it sends nothing on any of its
        ids (TPDO, heartbeat, EMCY, SDO answers) and hears nothing (SYNC, NMT, setpoints, SDO).
    bus_off_for_s: wall seconds until it is back (None: never), the way CiA 301 has a node
        return: a reset of communication, its boot-up message (heartbeat state 0x00), then
        pre-operational until an NMT start. Wall time: a controller's recovery does not wait for
        SYNCs, and in lockstep the rig stops sending them once it trips.
    bus_off_device: which device goes bus-off (encoder, pressures, valve_a, valve_b).
    babbling_id: from the model's start a node floods this id (0x002..0x07F: above NMT and the
        e-stop, below SYNC, so it outranks every frame of the protocol on a real bus), at
    babbling_rate_hz frames per second of model time (in lockstep so many per SYNC period).
    """

    drop_rate: float = 0.0
    drop_after_s: float = 0.0
    latency_s: float = 0.0
    latency_after_s: float = 0.0
    stuck_encoder_after_s: float | None = None
    noisy_pressure_pa: float = 0.0
    stuck_valve_after_s: float | None = None
    heartbeat_silence_after_s: float | None = None
    reversed_valve: bool = False
    bus_off_after_s: float | None = None
    bus_off_for_s: float | None = None
    bus_off_device: str = "encoder"
    babbling_id: int | None = None
    babbling_rate_hz: float = 1000.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not (0.0 <= self.drop_rate <= 1.0):
            raise ValueError(f"drop_rate must lie in [0, 1], got {self.drop_rate!r}")
        for name in ("latency_s", "noisy_pressure_pa", "drop_after_s", "latency_after_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        for name in ("stuck_encoder_after_s", "stuck_valve_after_s", "heartbeat_silence_after_s",
                     "bus_off_after_s", "bus_off_for_s"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be None or a time >= 0 s, got {value!r}")
        self._check_bus_faults()

    def _check_bus_faults(self) -> None:
        if self.bus_off_device not in BUS_OFF_DEVICES:
            raise ValueError(f"bus_off_device must be one of {', '.join(BUS_OFF_DEVICES)}, got {self.bus_off_device!r}")
        if self.babbling_id is not None and not BABBLING_IDS[0] <= self.babbling_id <= BABBLING_IDS[1]:
            raise ValueError(f"babbling_id must lie in {BABBLING_IDS[0]:#05x}..{BABBLING_IDS[1]:#05x}, "
                             f"got {self.babbling_id!r}")
        if not (math.isfinite(self.babbling_rate_hz) and 0.0 < self.babbling_rate_hz <= MAX_BABBLING_RATE_HZ):
            raise ValueError(f"babbling_rate_hz must lie in (0, {MAX_BABBLING_RATE_HZ:g}], got {self.babbling_rate_hz!r}")

    @property
    def any(self) -> bool:
        return self != FaultParams(seed=self.seed)

    def describe(self) -> str:
        """The active faults as one short string ('none' when healthy)."""
        active = []
        for name, after in (("drop_rate", "drop_after_s"), ("latency_s", "latency_after_s"), ("noisy_pressure_pa", "")):
            if getattr(self, name):
                active.append(f"{name}={getattr(self, name):g}")
                if after and getattr(self, after):
                    active.append(f"{after}={getattr(self, after):g}")
        for name in ("stuck_encoder_after_s", "stuck_valve_after_s", "heartbeat_silence_after_s"):
            if getattr(self, name) is not None:
                active.append(f"{name}={getattr(self, name):g}")
        if self.reversed_valve:
            active.append("reversed_valve")
        if self.bus_off_after_s is not None:
            back = "never back" if self.bus_off_for_s is None else f"back after {self.bus_off_for_s:g} s"
            active.append(f"bus_off_after_s={self.bus_off_after_s:g} ({self.bus_off_device}, {back})")
        if self.babbling_id is not None:
            active.append(f"babbling_id={self.babbling_id:#05x} at {self.babbling_rate_hz:g} Hz")
        return " ".join(active) or "none"


class FaultInjector:
    """Per-run fault state: seeded draws and one-shot timed faults."""

    def __init__(self, params: FaultParams) -> None:
        self.params = params
        self._rng = np.random.default_rng(params.seed)
        self.dropped = 0
        self.encoder_stuck = False
        self.valve_stuck = False
        self.bus_off = False                # the bus-off onset has come (once per run of the emulator)
        self.babbled = 0                    # babble frames due so far (sent or lost to a stall)
        self._pending = False
        self._update_pending()

    @property
    def timed_pending(self) -> bool:
        """Whether a stuck-encoder, stuck-valve or bus-off fault is still to come (the node's cheap per-SYNC test)."""
        return self._pending

    def drop(self, elapsed_s: float) -> bool:
        """Whether to drop the next sensor frame (one draw per frame, only when a rate is set and due)."""
        rate = self.params.drop_rate
        if rate <= 0.0 or elapsed_s < self.params.drop_after_s:
            return False
        if rate >= 1.0 or self._rng.random() < rate:
            self.dropped += 1
            return True
        return False

    def latency_s(self, elapsed_s: float) -> float:
        """How long the next sensor frame is held back (0 before latency_after_s)."""
        return self.params.latency_s if elapsed_s >= self.params.latency_after_s else 0.0

    def extra_pressure_noise(self) -> tuple[float, float, float]:
        std = self.params.noisy_pressure_pa
        if std <= 0.0:
            return (0.0, 0.0, 0.0)
        a, b, s = self._rng.standard_normal(3) * std
        return (float(a), float(b), float(s))

    def encoder_sticks_now(self, elapsed_s: float) -> bool:
        """True once, when the stuck-encoder time is reached."""
        after = self.params.stuck_encoder_after_s
        if self.encoder_stuck or after is None or elapsed_s < after:
            return False
        self.encoder_stuck = True
        self._update_pending()
        return True

    def valve_sticks_now(self, elapsed_s: float) -> bool:
        """True once, when the stuck-valve time is reached."""
        after = self.params.stuck_valve_after_s
        if self.valve_stuck or after is None or elapsed_s < after:
            return False
        self.valve_stuck = True
        self._update_pending()
        return True

    def bus_off_now(self, elapsed_s: float) -> bool:
        """True once, when the bus-off time is reached."""
        after = self.params.bus_off_after_s
        if self.bus_off or after is None or elapsed_s < after:
            return False
        self.bus_off = True
        self._update_pending()
        return True

    def babble_due(self, elapsed_s: float) -> int:
        """How many babble frames to send now, elapsed_s of model time after the model's start."""
        if self.params.babbling_id is None:
            return 0
        rate = self.params.babbling_rate_hz
        due = int(elapsed_s * rate) - self.babbled
        if due <= 0:
            return 0
        self.babbled += due
        return min(due, max(1, int(rate * BABBLE_BURST_S)))

    def _update_pending(self) -> None:
        p = self.params
        self._pending = ((p.stuck_encoder_after_s is not None and not self.encoder_stuck)
                         or (p.stuck_valve_after_s is not None and not self.valve_stuck)
                         or (p.bus_off_after_s is not None and not self.bus_off))

    def heartbeats_silent(self, elapsed_s: float) -> bool:
        after = self.params.heartbeat_silence_after_s
        return after is not None and elapsed_s >= after
