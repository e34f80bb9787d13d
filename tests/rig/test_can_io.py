"""CanRig (the rig's devices over CAN) against the emulator's node on python-can's `virtual` bus.

The node runs in a thread on its own Bus of the same channel; a third Bus, the bystander,
injects what a real bus can carry (an e-stop frame, an EMCY, a malformed or unknown frame)
and watches what the rig sends. Nothing here depends on how fast this (shared, loaded) machine
runs the threads: the heartbeat watchdogs are given 2 s, a heartbeat going silent is asked about
at a later time given to `fault(now)`, and the loop test runs in lockstep (each cycle waits for
its answers) with the e-stop sent at a given cycle.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import can
import pytest

from drivers.device_side import DeviceSide, SetpointFrame
from drivers.protocol import CanProtocol
from logs.record import LoopState
from logs.sink import MemorySink
from rig import build
from rig.can_io import ANSWER_LAG_SYNCS, CanRig
from rig.clock import SimulatedClock
from rig.config import ConfigError, RigConfig, load_config
from rig.emulate import build_node, node_params, open_port
from rig.loop import StopRequest
from rig.rig_io import BusInUseError, RigIOError

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "emulator-udp.yaml"
_channels = itertools.count()
# Every watchdog (heartbeats both ways, the valves' RPDO deadline): the emulator thread may wait for the
# GIL that long on a loaded machine without a fault that is not the test's.
WATCHDOG_S = 2.0
WAIT_S = WATCHDOG_S   # how long a cycle may wait for its answers (it returns as soon as they are in)


def virtual_config(*sets: str) -> RigConfig:
    channel = f"can-io-{next(_channels)}"
    return load_config(CONFIG, ["can.interface=virtual", f"can.channel={channel}", "can.bitrate=1000000",
                                "safety.widen=[heartbeat_timeout_s]", f"safety.heartbeat_timeout_s={WATCHDOG_S}",
                                # the valves' watchdog on the rig's heartbeat (0x1016), likewise
                                f"devices.consumer_heartbeat_s={WATCHDOG_S}",
                                f"emulator.heartbeat_timeout_s={WATCHDOG_S}",
                                f"devices.rpdo_deadline_s={WATCHDOG_S}", *sets])


class Emulator:
    """The emulator's node serving in a background thread until stopped.

    It answers every SYNC (stale_sync_periods 0): these tests send one SYNC and wait for its answers,
    as no real-time loop does. The real-time rule (a SYNC queued over two periods is not answered)
    dropped a lone SYNC that the node's thread, waiting for the GIL, read 2 ms late.
    """

    def __init__(self, config: RigConfig) -> None:
        params = replace(node_params(config), stale_sync_periods=0.0)
        self.node = build_node(config, open_port(config, params), params=params)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self.node.run, args=(self._stop.is_set,), daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.node.port.close()


class Bystander:
    """Another node on the bus: sends what the test wants, records what the rig sends."""

    def __init__(self, config: RigConfig) -> None:
        self.bus = can.Bus(**config.can.bus_kwargs())
        self.side = DeviceSide(CanProtocol())

    def send(self, msg: can.Message) -> None:
        self.bus.send(msg)

    def setpoints(self) -> list[SetpointFrame]:
        seen = []
        while (msg := self.bus.recv(0.0)) is not None:
            frame = self.side.parse(msg)
            if isinstance(frame, SetpointFrame):
                seen.append(frame)
        return seen


@pytest.fixture
def config() -> RigConfig:
    return virtual_config()


@pytest.fixture
def emulator(config: RigConfig) -> Iterator[Emulator]:
    emulator = Emulator(config)
    yield emulator
    emulator.stop()


@pytest.fixture
def bystander(config: RigConfig) -> Iterator[Bystander]:
    bystander = Bystander(config)
    yield bystander
    bystander.bus.shutdown()


@pytest.fixture
def rig(config: RigConfig, emulator: Emulator) -> Iterator[CanRig]:
    rig = build.can_rig(config)
    rig.configure(time.perf_counter())
    rig.arm(time.perf_counter())
    yield rig
    rig.make_safe()
    rig.close()


def cycle(rig: CanRig, n: int = 1, wait_s: float = WAIT_S):
    """n SYNC cycles with the setpoint 0; the last cycle's Sample."""
    for k in range(n):
        rig.trigger(k, time.perf_counter())
        sample = rig.collect(k, time.perf_counter() + wait_s)
        rig.send((0.0,), time.perf_counter())
    return sample


def test_configure_finds_the_devices_and_each_sync_is_answered(rig: CanRig) -> None:
    samples = [cycle(rig) for _ in range(20)]
    answered = [s for s in samples if s.fresh_position and s.fresh_pressure]
    assert len(answered) == 20, [(s.fresh_position, s.fresh_pressure) for s in samples]
    # Near where the emulated piston rests: once armed it drifts on the initial pressure imbalance (~1.5 mm
    # in 35 ms), so how near depends on how fast this loaded machine runs the 20 cycles.
    assert answered[-1].position_m == pytest.approx(-0.5, abs=1e-2)
    assert rig.fault(time.perf_counter()) is None


def test_an_estop_frame_is_a_fault(rig: CanRig, bystander: Bystander) -> None:
    bystander.send(bystander.side.estop(source_node=0x05, reason=2))
    cycle(rig, 3)
    assert rig.fault(time.perf_counter()) == "e-stop frame from node 0x05 (reason 2)"


def test_an_emcy_is_a_fault_naming_the_device(rig: CanRig, bystander: Bystander) -> None:
    bystander.send(bystander.side.emcy("valve_a", 0x5000, error_register=0x01))
    cycle(rig, 3)
    assert rig.fault(time.perf_counter()) == "EMCY from valve_a (node 0x30): error code 0x5000"


def test_a_silent_device_is_a_heartbeat_fault(rig: CanRig, emulator: Emulator) -> None:
    cycle(rig, 3)
    assert rig.fault(time.perf_counter()) is None
    emulator.stop()
    later = time.perf_counter() + WATCHDOG_S + 0.1     # asked past the timeout: no sleep
    faults = rig.heartbeats.check(later)
    assert {f.role for f in faults} == set(rig.device_roles) and {f.kind for f in faults} == {"late"}


def test_malformed_and_unknown_frames_are_counted_and_harmless(rig: CanRig, bystander: Bystander) -> None:
    protocol = CanProtocol()
    bystander.send(can.Message(arbitration_id=protocol.ids.encoder, data=b"\x01\x02", is_extended_id=False))
    bystander.send(can.Message(arbitration_id=0x555, data=b"\x00", is_extended_id=False))
    cycle(rig, 3)
    # The wrong-length frame of a device id is counted; the foreign id never passes the bus filter.
    assert rig.health.wrong_dlc >= 1 and rig.health.unknown_id == 0
    assert rig.fault(time.perf_counter()) is None
    samples = [cycle(rig) for _ in range(5)]
    assert any(s.fresh_position for s in samples)


def test_make_safe_disables_every_valve_at_zero(rig: CanRig, bystander: Bystander) -> None:
    cycle(rig, 3)
    bystander.setpoints()
    rig.make_safe()
    time.sleep(0.05)
    last = bystander.setpoints()[-1]
    assert last.setpoint_m == 0.0 and not last.enable


def test_no_devices_is_one_line_naming_the_silent_nodes() -> None:
    config = virtual_config()
    rig = build.can_rig(config)
    rig.settings = replace(rig.settings, boot_timeout_s=0.2)
    with pytest.raises(RigIOError) as error:
        rig.configure(time.perf_counter())
    message = str(error.value)
    assert "\n" not in message
    assert "encoder (node 0x10)" in message and "pressures (node 0x20)" in message and "valve_a (node 0x30)" in message
    rig.close()


class EStopAtCycle(MemorySink):
    """A sink that has the bystander send an e-stop frame once the loop has logged `at` cycles."""

    def __init__(self, bystander: Bystander, at: int) -> None:
        super().__init__()
        self.bystander, self.at = bystander, at
        self.sent_after: int | None = None

    def write_cycle(self, record, frames=()) -> None:
        super().write_cycle(record, frames)
        if self.sent_after is None and len(self.cycles) == self.at:
            self.bystander.send(self.bystander.side.estop(source_node=0x05, reason=1))
            self.sent_after = record.cycle


def test_loop_over_can_trips_on_an_estop_frame_and_ends_with_the_valve_disabled() -> None:
    # Lockstep: each cycle waits for its answers (the emulator thread may wait for the GIL here), and the
    # e-stop goes out at a cycle, not at a wall-clock time.
    config = virtual_config("loop.period_s=0.004", "loop.lockstep=true", "safety.following_error_m=0.5")
    emulator, bystander = Emulator(config), Bystander(config)
    sink = EStopAtCycle(bystander, at=100)
    loop = build.rig_loop(config, build.can_rig(config), SimulatedClock(), sinks=[sink], stop=StopRequest(),
                          duration_s=2.0)
    try:
        result = loop.run()
        time.sleep(0.05)
        last = bystander.setpoints()[-1]
    finally:
        loop.io.close()
        emulator.stop()
        bystander.bus.shutdown()
    assert result.trip == "e-stop frame from node 0x05 (reason 1)"
    assert result.final_state is LoopState.FAULT
    assert sink.sent_after is not None
    # The frame is in the rig's queue before its next cycle collects: it trips there, long before the end.
    assert sink.sent_after < result.records[-1].cycle <= sink.sent_after + 2
    assert last.setpoint_m == 0.0 and not last.enable
    assert [e.message.split(":")[0] for e in sink.events if e.kind in ("state", "trip")][-1] == "FAULT"


def test_reset_faults_clears_a_latched_estop_at_the_valve(rig: CanRig, bystander: Bystander, emulator: Emulator) -> None:
    bystander.send(DeviceSide(CanProtocol()).estop(0x7F, 4))
    cycle(rig, 3)
    assert all(v.safe_reason == "estop" for v in emulator.node.valves)
    rig.reset_faults()
    rig.arm(0.0)
    cycle(rig, 3)
    assert all(v.safe_reason is None and v.enabled for v in emulator.node.valves)


# -- SDO bring-up ------------------------------------------------------------------------------------------
def test_configure_sets_every_device_over_sdo_and_reads_it_back(rig: CanRig, emulator: Emulator) -> None:
    valve = emulator.node.valves[0]
    assert valve.deadline_s == pytest.approx(WATCHDOG_S) and valve.consumer.timeout_s == pytest.approx(WATCHDOG_S)
    assert valve.consumer.node_id == 0x01 and valve.schedule.every == 10
    assert all(d.heartbeat.period_s == pytest.approx(0.1) for d in emulator.node.devices.values())
    assert rig.bringup is not None and set(rig.bringup.identities) == {"encoder", "pressures", "valve_a"}
    assert rig.bringup.identities["valve_a"].device_type == 0x198


def bring_up_error(config: RigConfig) -> str:
    rig = build.can_rig(config)
    rig.settings = replace(rig.settings, boot_timeout_s=0.5)
    try:
        with pytest.raises(RigIOError) as error:
            rig.configure(time.perf_counter())
    finally:
        rig.close()
    assert "\n" not in str(error.value)
    return str(error.value)


def test_a_device_that_reads_back_another_value_stops_bring_up_naming_node_object_value() -> None:
    config = virtual_config()
    emulator = Emulator(config)
    try:
        emulator.node.valves[0].dictionary.on_read(0x1400, 5, lambda: 0)   # a device that ignores the write
        message = bring_up_error(config)
    finally:
        emulator.stop()
    assert f"valve_a (node 0x30): 0x1400:05 Event timer (deadline) reads 0 after writing {WATCHDOG_S * 1000:.0f}" in message


def test_a_device_of_another_type_stops_bring_up() -> None:
    config = virtual_config("emulator.device_types={pressures: 0x00000198}")
    emulator = Emulator(config)
    try:
        message = bring_up_error(config)
    finally:
        emulator.stop()
    assert "pressures (node 0x20): 0x1000 device type is 0x00000198, its EDS (cia404) says 0x00010194" in message


def test_dbc_devices_need_the_explicit_switch_and_run_without_sdo_with_a_warning() -> None:
    with pytest.raises(ConfigError, match="devices.encoder.driver: dbc devices get no SDO bring-up"):
        build.can_rig(virtual_config("devices.encoder.driver=dbc"))
    config = virtual_config("devices.encoder.driver=dbc", "devices.allow_without_sdo=true")
    emulator = Emulator(config)          # the emulated encoder has no SDO server either
    rig = build.can_rig(config)
    try:
        assert emulator.node.devices["encoder"].sdo is None
        assert rig.notes and "encoder (node 0x10)" in rig.notes[0] and "neither set nor checked" in rig.notes[0]
        rig.configure(time.perf_counter())
        rig.arm(time.perf_counter())
        assert cycle(rig, 5).fresh_position
        assert set(rig.bringup.identities) == {"pressures", "valve_a"}
    finally:
        rig.make_safe()
        rig.close()
        emulator.stop()


LATE_S = 0.3        # the latency fault: every sensor answer leaves this long after its SYNC
SETTLE_S = 2 * LATE_S
PERIOD_S = 1e-3     # the SYNC times the test gives trigger(): the lags follow from them, not from the machine


@pytest.mark.parametrize("syncs_later, taken", [(1, True), (ANSWER_LAG_SYNCS, True), (ANSWER_LAG_SYNCS + 1, False)])
def test_an_answer_that_came_late_is_taken_by_a_later_cycle_at_its_sync_time(syncs_later: int, taken: bool) -> None:
    """Answers that come after their cycle's wait: the cycle that reads the answer to SYNC k
    (syncs_later SYNCs on) takes it with its SYNC's age as the lag, up to ANSWER_LAG_SYNCS old, and once only."""
    config = virtual_config(f"emulator.faults.latency_s={LATE_S}")
    emulator = Emulator(config)
    rig = build.can_rig(config)
    try:
        rig.configure(time.perf_counter())
        rig.arm(time.perf_counter())
        rig.trigger(0, 0.0)                                    # SYNC k: its answers take LATE_S
        early = rig.collect(0, time.perf_counter() + 0.02)
        assert not early.fresh_position and not early.fresh_pressure
        time.sleep(SETTLE_S)                                   # now they are queued, unread
        for later in range(1, syncs_later + 1):                # SYNCs k+1.. go out; their answers are LATE_S away
            rig.trigger(later, later * PERIOD_S)
        sample = rig.collect(syncs_later, time.perf_counter() + 0.02)
        assert sample.fresh_position is taken and sample.fresh_pressure is taken, sample
        assert sample.frames_missing >= 2        # its own SYNC unanswered yet: the answers taken are older
        if taken:
            assert sample.position_lag_s == pytest.approx(syncs_later * PERIOD_S)
            assert sample.position_m == pytest.approx(-0.5, abs=1e-2)
        else:
            assert sample.position_lag_s == 0.0
        rig.trigger(syncs_later + 1, (syncs_later + 1) * PERIOD_S)
        again = rig.collect(syncs_later + 1, time.perf_counter() + 0.02)
        assert not again.fresh_position and not again.fresh_pressure   # the same answer is never taken twice
    finally:
        rig.make_safe()
        rig.close()
        emulator.stop()


def test_devices_without_the_sync_counter_byte_are_matched_by_arrival() -> None:
    """Catalogue devices (no object 0x2000 in their TPDO): the emulator sends each TPDO one byte short,
    the rig takes the answer that arrives after its SYNC as that SYNC's."""
    config = virtual_config(*(f"devices.{role}.sync_counter=false" for role in ("encoder", "pressures", "valve_a")))
    emulator = Emulator(config)
    rig = build.can_rig(config)
    try:
        rig.configure(time.perf_counter())
        rig.arm(time.perf_counter())
        samples = [cycle(rig) for _ in range(30)]
        answered = [s for s in samples if s.fresh_position and s.fresh_pressure]
        assert len(answered) == 30, [(s.fresh_position, s.fresh_pressure) for s in samples]
        assert answered[-1].position_m == pytest.approx(-0.5, abs=1e-2)
        assert answered[-1].pressure_a_pa > 1e5
        assert rig.health.wrong_dlc == 0 and rig.fault(time.perf_counter()) is None
    finally:
        rig.make_safe()
        rig.close()
        emulator.stop()


def test_a_device_without_the_counter_byte_that_the_config_does_not_declare_goes_stale() -> None:
    """The emulator's encoder sends short frames but the rig's config expects the counter: counted, never fresh."""
    emulator_config = virtual_config("devices.encoder.sync_counter=false")
    emulator = Emulator(emulator_config)
    rig = build.can_rig(virtual_config(f"can.channel={emulator_config.can.channel}"))
    try:
        rig.configure(time.perf_counter())
        rig.arm(time.perf_counter())
        samples = [cycle(rig, wait_s=0.5) for _ in range(10)]   # each waits in vain for the encoder
        assert not any(s.fresh_position for s in samples) and any(s.fresh_pressure for s in samples)
        assert rig.health.wrong_dlc >= 5
    finally:
        rig.make_safe()
        rig.close()
        emulator.stop()


# -- another master on the bus; a babbling node ------------------------------------------------------------
def test_another_master_on_the_bus_is_refused_before_any_frame_of_ours(bystander: Bystander) -> None:
    config = virtual_config("can.master_listen_s=0.2")
    stop = threading.Event()

    def other_master() -> None:
        bus = can.Bus(**config.can.bus_kwargs())
        while not stop.wait(2e-3):
            bus.send(can.Message(arbitration_id=0x080, data=b"\x01", is_extended_id=False))
        bus.shutdown()

    sender = threading.Thread(target=other_master, daemon=True)
    sender.start()
    rig = build.can_rig(config)
    try:
        with pytest.raises(BusInUseError) as error:
            rig.configure(time.perf_counter())
    finally:
        stop.set()
        sender.join(2)
    line = str(error.value)
    assert "\n" not in line and "another master" in line and "SYNC (0x080)" in line and "Hz" in line
    rig.make_safe()
    rig.close()                      # nothing to close, nothing sent: not even the NMT of a normal close
    heard = []
    while (msg := bystander.bus.recv(0.0)) is not None:
        if msg.arbitration_id != 0x080:
            heard.append(msg)
    assert heard == []


def test_alone_on_the_bus_the_rig_listens_the_window_then_comes_up(config: RigConfig, emulator: Emulator) -> None:
    rig = build.can_rig(config)
    assert rig.settings.master_listen_s == 2 * config.can.heartbeat_period_s   # the default: two heartbeat periods
    rig.settings = replace(rig.settings, master_listen_s=0.15)
    started = time.perf_counter()
    rig.configure(started)
    try:
        assert time.perf_counter() - started >= 0.15
        assert any(cycle(rig).fresh_position for _ in range(10))
    finally:
        rig.make_safe()
        rig.close()


@pytest.mark.parametrize(("rate_hz", "trips"), [(300.0, False), (8000.0, True)])
def test_a_babbling_node_is_counted_and_trips_on_the_bus_load(rate_hz: float, trips: bool) -> None:
    # The babble shares this interpreter with the rig: heartbeats may come late, which is not this test's point.
    config = virtual_config(f"emulator.faults.babbling_id={0x012}", f"emulator.faults.babbling_rate_hz={rate_hz}",
                            "safety.heartbeat_timeout_s=1.0")
    emulator = Emulator(config)
    rig = build.can_rig(config)
    try:
        rig.configure(time.perf_counter())
        rig.arm(time.perf_counter())
        faults = []
        for _ in range(300):         # three windows of 0.1 s of cycles
            cycle(rig)
            faults.append(rig.fault(time.perf_counter()))
            time.sleep(5e-4)
    finally:
        rig.make_safe()
        rig.close()
        emulator.stop()
    assert rig.health.unknown_id > 0 and rig.health.last_unknown_id == 0x012
    tripped = [f for f in faults if f is not None]
    overload = [f for f in tripped if f.startswith("bus load ")]
    if trips:
        assert overload and "safety.max_bus_load (80%)" in overload[0] and "last 0x012" in overload[0]
    else:
        assert overload == [] and 0.0 < rig.peak_bus_load < 0.8   # (these cycles run slower than 1 kHz)


@pytest.mark.parametrize("command", [["run", "--no-log", "--quiet"], ["bus", "scan"], ["commission", "bus", "--yes"]])
def test_each_master_command_refuses_another_master_with_exit_1_and_one_line(
        command: list[str], capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from rig.cli import main

    channel = f"can-io-{next(_channels)}"
    stop = threading.Event()

    def other_master() -> None:
        bus = can.Bus(interface="virtual", channel=channel)
        while not stop.wait(2e-3):
            bus.send(can.Message(arbitration_id=0x080, data=b"\x07", is_extended_id=False))
        bus.shutdown()

    sender = threading.Thread(target=other_master, daemon=True)
    sender.start()
    sets = ["--set", "can.interface=virtual", "--set", f"can.channel={channel}", "--set", "can.bitrate=1000000"]
    args = [*command[:2], str(CONFIG), *command[2:], *sets] if command[0] == "bus" else \
        [command[0], str(CONFIG), *command[1:], *sets]
    if command[0] == "commission":
        args += ["--calibration", str(tmp_path / "calibration.yaml")]
    try:
        code = main(args)
    finally:
        stop.set()
        sender.join(2)
    err = [line for line in capsys.readouterr().err.splitlines() if "another master" in line]
    assert code == 1
    assert len(err) == 1 and "SYNC (0x080)" in err[0] and "nothing was sent" in err[0]
