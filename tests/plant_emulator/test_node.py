"""The emulator's CAN node on python-can's in-process `virtual` bus, driven step by step.

The rig side of every test is the drivers' own rig-side classes (SyncProducer,
ValveAmplifier, NmtMaster, Encoder, ...), so these tests also check that the
node and the drivers agree on the protocol. Time is a fake clock the test moves.
"""

from __future__ import annotations

import itertools
import statistics
import threading
import time
from dataclasses import dataclass, field, replace

import can
import pytest

from controllers.types import CylinderParams, ValveLayout
from drivers import (
    BusPort,
    CanProtocol,
    EmcyMonitor,
    Encoder,
    FrameRouter,
    NmtMaster,
    NmtState,
    PressureSensors,
    StatusWord,
    SyncProducer,
    ValveAmplifier,
)
from drivers.device_side import DeviceSide
from plant_emulator import Plant, PlantParams, PlantState, SensorModel, SensorParams
from plant_emulator.faults import FaultParams
from plant_emulator.node import EMCY_ERROR_RESET, EMCY_HEARTBEAT_ERROR, EmulatorNode, NodeParams

_channels = itertools.count()
MID_STROKE = PlantState(x1=0.0, x2=0.0, x3=4.0e5, x4=4.0e5)   # balanced: the piston rests without a command


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@dataclass
class Rig:
    """The rig's side: drivers' devices on a second virtual bus of the same channel."""

    protocol: CanProtocol
    port: BusPort
    router: FrameRouter
    sync: SyncProducer
    nmt: NmtMaster
    encoder: Encoder
    pressures: PressureSensors
    valves: list[ValveAmplifier]
    emcy: EmcyMonitor
    frames: list[can.Message] = field(default_factory=list)

    def receive(self) -> list[can.Message]:
        """Every frame queued for the rig now (also routed to its devices)."""
        got = []
        while (msg := self.port.recv(0.0)) is not None:
            self.router.dispatch(msg)
            got.append(msg)
        self.frames.extend(got)
        return got

    def heartbeat(self) -> None:
        self.port.send(can.Message(arbitration_id=self.protocol.ids.heartbeat["rig"], data=bytes((5,)),
                                   is_extended_id=False))


@dataclass
class Setup:
    node: EmulatorNode
    rig: Rig
    clock: FakeClock
    buses: list[can.BusABC]

    def step(self, dt_s: float = 0.0) -> list[can.Message]:
        """Move time, let the node handle what is queued and do its timed work; the rig's new frames."""
        self.clock.t += dt_s
        self.node.poll()
        self.node.service()
        return self.rig.receive()

    def cycle(self, spool_m: tuple[float, ...] | None = None, dt_s: float = 1.0e-3) -> tuple[int, list[can.Message]]:
        """One loop cycle: SYNC, the node answers, the rig sends setpoints; then time moves on."""
        counter = self.rig.sync.send()
        answers = self.step()
        if spool_m is not None:
            for valve, spool in zip(self.rig.valves, spool_m, strict=True):
                valve.send_setpoint(spool)
            self.step()
        self.clock.t += dt_s
        return counter, answers


def make_setup(layout: ValveLayout = ValveLayout.FIVE_PORT, initial: PlantState = MID_STROKE,
               sensors: SensorParams | None = None, **node_kwargs) -> Setup:
    channel = f"node-test-{next(_channels)}"
    node_bus = can.Bus(interface="virtual", channel=channel)
    rig_bus = can.Bus(interface="virtual", channel=channel)
    protocol = CanProtocol()
    clock = FakeClock()
    plant = Plant(PlantParams(cylinder=CylinderParams(layout=layout)), initial)
    # The stale-SYNC rule compares receive timestamps with the wall clock, which a loaded machine moves
    # by milliseconds between two steps of this fake clock: off here, on where a test asks for it.
    node_kwargs.setdefault("stale_sync_periods", 0.0)
    params = NodeParams(layout=layout, **node_kwargs)
    node = EmulatorNode(params, plant, SensorModel(sensors or SensorParams()),
                        BusPort(node_bus, own_ids=protocol.device_tx_ids(layout)), clock=clock)
    port = BusPort(rig_bus, own_ids=protocol.rig_tx_ids(layout))
    router = FrameRouter(protocol, port.health)
    valves = [ValveAmplifier(protocol, port, i) for i in range(layout.valve_count)]
    roles = ["encoder", "pressures", "valve_a", "valve_b"][: 2 + layout.valve_count]
    rig = Rig(protocol, port, router, SyncProducer(protocol, port), NmtMaster(protocol, port),
              Encoder(protocol), PressureSensors(protocol), valves, EmcyMonitor(protocol, roles))
    router.attach(rig.encoder, rig.pressures, rig.emcy, *valves)
    return Setup(node, rig, clock, [node_bus, rig_bus])


@pytest.fixture
def setup():
    made: list[Setup] = []

    def factory(**kwargs) -> Setup:
        s = make_setup(**kwargs)
        made.append(s)
        return s

    yield factory
    for s in made:
        for bus in s.buses:
            bus.shutdown()


def started(s: Setup) -> Setup:
    """Booted and NMT-started (the sequence the rig runs at configure time)."""
    s.node.start()
    s.rig.nmt.start()
    s.step()
    s.rig.frames.clear()
    return s


def ids_of(frames: list[can.Message]) -> list[int]:
    return [m.arbitration_id for m in frames]


# -- boot and NMT ------------------------------------------------------------------------
def test_boot_up_then_pre_operational_until_nmt_start(setup) -> None:
    s = setup()
    s.node.start()
    boot = s.rig.receive()
    hb = s.rig.protocol.ids.heartbeat
    assert sorted(ids_of(boot)) == sorted([hb["encoder"], hb["pressures"], hb["valve_a"]])
    assert all(m.data == bytes((NmtState.BOOT_UP,)) for m in boot)
    s.rig.sync.send()
    assert s.step() == []                       # pre-operational: no PDOs
    assert s.node.stats.syncs_ignored == 1
    s.rig.nmt.start()
    counter, answers = s.cycle()
    assert s.rig.encoder.fresh(counter) and s.rig.pressures.fresh(counter)


def test_self_starting_devices_answer_without_nmt(setup) -> None:
    s = setup(start_operational=True)
    s.node.start()
    counter, _ = s.cycle()
    assert s.rig.encoder.fresh(counter)


def test_heartbeats_carry_each_device_state(setup) -> None:
    s = started(setup(heartbeat_period_s=0.1))
    s.rig.nmt.stop("pressures")
    frames = s.step(0.1)
    hb = s.rig.protocol.ids.heartbeat
    states = {m.arbitration_id: m.data[0] for m in frames}
    assert states == {hb["encoder"]: NmtState.OPERATIONAL, hb["pressures"]: NmtState.STOPPED,
                      hb["valve_a"]: NmtState.OPERATIONAL}
    assert s.step(0.05) == []                   # not due again before its period
    assert len(s.step(0.06)) == 3


def test_nmt_stop_silences_the_pdos_and_start_resumes(setup) -> None:
    s = started(setup())
    s.rig.nmt.stop()
    _, answers = s.cycle()
    assert answers == []
    s.rig.nmt.start()
    counter, answers = s.cycle()
    assert s.rig.encoder.fresh(counter) and s.rig.pressures.fresh(counter)


def test_reset_node_repeats_the_boot_up(setup) -> None:
    s = started(setup())
    s.rig.nmt.reset_node("encoder")
    frames = s.step()
    assert ids_of(frames) == [s.rig.protocol.ids.heartbeat["encoder"]] and frames[0].data[0] == 0
    assert s.node.nmt_state["encoder"] is NmtState.PRE_OPERATIONAL
    assert s.node.nmt_state["pressures"] is NmtState.OPERATIONAL


# -- SYNC and sensor frames ----------------------------------------------------------------------
def test_sync_answers_every_sensor_frame_with_its_counter(setup) -> None:
    s = started(setup(sensors=SensorParams(pressure_noise_a_pa=0.0)))
    protocol = s.rig.protocol
    for _ in range(12):
        counter, answers = s.cycle()
        expected = {protocol.ids.encoder, protocol.ids.pressures}
        if protocol.due_on_sync("ValveA_Status", counter):
            expected.add(protocol.ids.valve_status[0])
        assert set(ids_of(answers)) == expected
        assert s.rig.encoder.fresh(counter) and s.rig.pressures.fresh(counter)
    truth = s.node.plant.state
    assert s.rig.encoder.read().position_m == pytest.approx(truth.x1, abs=0.5e-6)
    pressures = s.rig.pressures.read()
    assert pressures.pressure_a_pa == pytest.approx(truth.x3, abs=20)      # DBC scale 20 Pa/bit
    assert pressures.supply_pa == pytest.approx(6.0e5, abs=20)
    assert s.rig.valves[0].latest is not None and s.rig.valves[0].latest.safe_position  # not yet enabled
    assert s.rig.port.health.frames_bad == 0


@pytest.mark.parametrize("lockstep", [False, True])
def test_a_sync_queued_beyond_two_periods_is_not_answered_in_real_time(setup, lockstep: bool) -> None:
    """After a stall the node answers the newest SYNC, not the backlog (lockstep answers every one)."""
    s = started(setup(lockstep=lockstep, stale_sync_periods=2.0))
    protocol = s.rig.protocol

    def sync(counter: int, queued_s: float) -> can.Message:
        return can.Message(arbitration_id=protocol.ids.sync, data=bytes((counter,)), is_extended_id=False,
                           timestamp=time.time() - queued_s)

    s.node.handle(sync(7, queued_s=5e-3))          # sat in the queue for five periods
    encoder_answers = len([m for m in s.rig.receive() if m.arbitration_id == protocol.ids.encoder])
    s.node.handle(sync(8, queued_s=0.5e-3))
    s.rig.receive()
    assert s.rig.encoder.fresh(8)
    if lockstep:
        assert encoder_answers == 1 and s.node.stats.syncs_stale == 0 and s.node.stats.syncs_served == 2
    else:
        assert encoder_answers == 0 and s.node.stats.syncs_stale == 1 and s.node.stats.syncs_served == 1


def test_encoder_quantises_to_its_resolution(setup) -> None:
    s = started(setup(initial=replace(MID_STROKE, x1=0.123456789),
                      sensors=SensorParams(encoder_resolution_m=1e-5)))
    s.cycle()
    assert s.rig.encoder.read().counts == round(s.node.plant.state.x1 / 1e-5)


# -- setpoints -----------------------------------------------------------------------------------------
def test_setpoint_is_applied_and_moves_the_piston_its_way(setup) -> None:
    s = started(setup())
    s.cycle(spool_m=(0.4e-3,))
    assert s.node.commands() == pytest.approx((0.4e-3,), abs=1e-7)
    for _ in range(150):
        s.cycle(spool_m=(0.4e-3,))
    forward = s.rig.encoder.read().position_m
    assert forward > 0.01                          # positive spool opens A to supply: +x
    for _ in range(300):
        s.cycle(spool_m=(-0.4e-3,))
    assert s.rig.encoder.read().position_m < forward - 0.01
    status = s.rig.valves[0].latest
    assert status.enabled and not status.safe_position
    assert status.spool_actual_m == pytest.approx(-0.4e-3, abs=1e-7)


def test_setpoint_held_between_frames_and_model_follows_wall_time(setup) -> None:
    s = started(setup())
    s.cycle(spool_m=(0.3e-3,))
    s.step(0.05)                                   # no SYNC, no setpoint: the model runs on
    assert s.node.plant.t_s == pytest.approx(s.node.elapsed_s(), abs=1e-9)
    assert s.node.plant.t_s > 0.05
    assert s.node.commands() == pytest.approx((0.3e-3,), abs=1e-7)
    assert s.node.plant.state.x2 > 0


def test_model_rests_until_a_valve_is_enabled(setup) -> None:
    s = setup(initial=PlantState(x1=-0.5, x2=0.0, x3=4.5e5, x4=4.2e5))   # would leave the stop at once
    s.node.start()
    s.step(0.5)
    assert s.node.plant.t_s == 0.0 and s.node.plant.state.x1 == -0.5
    s.rig.nmt.start()
    s.step(0.2)
    assert s.node.plant.t_s == 0.0                 # operational, but the valve is not enabled yet
    s.rig.valves[0].send_setpoint(0.0, enable=True)
    s.step()
    s.step(0.05)
    assert s.node.plant.t_s == pytest.approx(0.05, abs=1e-9) and s.node.plant.state.x1 > -0.5


def test_disabled_valve_holds_the_safe_position(setup) -> None:
    s = started(setup())
    s.rig.valves[0].send_setpoint(0.5e-3, enable=False)
    s.step()
    assert s.node.commands() == (0.0,)
    for _ in range(10):
        counter, _ = s.cycle()
    assert s.rig.valves[0].latest.safe_position and not s.rig.valves[0].latest.enabled


def test_setpoint_beyond_the_valve_is_clamped_with_the_status_bit(setup) -> None:
    s = started(setup())
    for _ in range(10):
        s.cycle(spool_m=(2.5e-3,))                 # inside the DBC's +-3 mm, beyond the valve's 1 mm
    assert s.node.commands() == pytest.approx((1.0e-3,))
    assert s.rig.valves[0].latest.status & StatusWord.SETPOINT_CLAMPED
    for _ in range(10):
        s.cycle(spool_m=(0.5e-3,))
    assert not s.rig.valves[0].latest.status & StatusWord.SETPOINT_CLAMPED


def test_setpoints_ignored_when_not_operational(setup) -> None:
    s = setup()
    s.node.start()
    s.rig.valves[0].send_setpoint(0.5e-3)
    s.step()
    assert s.node.commands() == (0.0,) and s.node.stats.setpoints_ignored == 1


def test_two_valve_layout_drives_both_valves(setup) -> None:
    s = started(setup(layout=ValveLayout.TWO_THREE_PORT))
    for _ in range(10):
        counter, answers = s.cycle(spool_m=(0.2e-3, -0.3e-3))
    assert s.node.commands() == pytest.approx((0.2e-3, -0.3e-3), abs=1e-7)
    assert [v.latest.spool_actual_m for v in s.rig.valves] == pytest.approx([0.2e-3, -0.3e-3], abs=1e-7)


# -- heartbeat watchdog, e-stop -------------------------------------------------------------------------
def test_rig_heartbeat_loss_sends_the_valve_safe_with_emcy(setup) -> None:
    s = started(setup(rig_heartbeat_timeout_s=0.3))
    s.rig.heartbeat()
    for _ in range(5):
        s.cycle(spool_m=(0.5e-3,))
    s.step(0.2)                                    # 0.205 s since the heartbeat: still fine
    assert s.node.commands() == pytest.approx((0.5e-3,), abs=1e-7) and not s.rig.emcy.active
    s.step(0.11)
    assert s.node.commands() == (0.0,)
    event = s.rig.emcy.active["valve_a"]
    assert event.error_code == EMCY_HEARTBEAT_ERROR
    assert s.node.stats.heartbeat_trips == 1
    # 0x1029:01 = 0 (the EDS default): the valve falls back to pre-operational, the sensors go on
    assert s.node.nmt_state == {"encoder": NmtState.OPERATIONAL, "pressures": NmtState.OPERATIONAL,
                                "valve_a": NmtState.PRE_OPERATIONAL}
    s.rig.heartbeat()
    s.rig.nmt.start("valve_a")
    for _ in range(10):                            # latched: enable alone does not reopen it
        s.cycle(spool_m=(0.5e-3,))
    status = s.rig.valves[0].latest
    assert status.safe_position and status.fault and not status.enabled
    assert s.node.commands() == (0.0,) and s.node.stats.heartbeat_trips == 1   # one EMCY, not one per cycle
    s.rig.valves[0].fault_reset()
    s.step()
    assert s.rig.emcy.events[-1].error_code == EMCY_ERROR_RESET and "valve_a" not in s.rig.emcy.active
    s.cycle(spool_m=(0.5e-3,))
    assert s.node.commands() == pytest.approx((0.5e-3,), abs=1e-7)


def test_a_rig_that_leaves_with_the_valve_disabled_is_no_heartbeat_trip(setup) -> None:
    s = started(setup(rig_heartbeat_timeout_s=0.1))
    s.rig.heartbeat()
    s.cycle(spool_m=(0.5e-3,))
    s.rig.valves[0].disable()                      # the rig's clean end: the safe command, then it goes
    s.step()
    s.step(0.2)
    assert s.rig.emcy.active["valve_a"].error_code == EMCY_HEARTBEAT_ERROR   # the device still says it
    assert s.node.stats.heartbeat_trips == 0 and s.node.stats.heartbeat_ended_safe == 1
    assert "heartbeat ended 1 time(s) with the valve already safe" in s.node.summary()
    assert "0 heartbeat trips" in s.node.summary()


def test_watchdog_is_armed_by_the_first_rig_heartbeat(setup) -> None:
    s = started(setup(rig_heartbeat_timeout_s=0.1))
    s.cycle(spool_m=(0.5e-3,))
    s.step(1.0)
    assert s.node.commands() == pytest.approx((0.5e-3,), abs=1e-7) and s.node.stats.heartbeat_trips == 0


def test_estop_frame_latches_the_safe_position(setup) -> None:
    s = started(setup())
    s.cycle(spool_m=(0.5e-3,))
    s.rig.port.send(DeviceSide(s.rig.protocol).estop(source_node=1, reason=1))
    s.step()
    s.cycle(spool_m=(0.5e-3,))
    assert s.node.commands() == (0.0,)
    s.rig.valves[0].fault_reset()
    s.cycle(spool_m=(0.5e-3,))
    assert s.node.commands() == pytest.approx((0.5e-3,), abs=1e-7)


# -- faults ------------------------------------------------------------------------------------------------
def test_drop_rate_one_drops_every_sensor_frame(setup) -> None:
    s = started(setup(faults=FaultParams(drop_rate=1.0), lockstep=True))   # lockstep: no SYNC refused as stale
    for _ in range(20):
        _, answers = s.cycle()
        assert answers == []
    assert s.node.stats.frames_dropped == 20 * 2 + 2   # encoder + pressures, valve status on 2 SYNCs


def test_drop_rate_drops_about_that_share_reproducibly(setup) -> None:
    def dropped(seed: int) -> list[int]:
        # lockstep: no SYNC is refused as stale when this machine stalls the test for 2 ms
        s = started(setup(faults=FaultParams(drop_rate=0.3, seed=seed), lockstep=True))
        return [len(s.cycle()[1]) for _ in range(200)]

    first = dropped(7)
    missing = sum(2 - min(n, 2) for n in first) / 400
    assert 0.2 < missing < 0.4
    assert dropped(7) == first and dropped(8) != first


def test_latency_delays_frames_without_blocking_the_next_sync(setup) -> None:
    s = started(setup(faults=FaultParams(latency_s=0.0025)))
    first = s.rig.sync.send()
    assert s.step() == []
    second = s.rig.sync.send()
    assert s.step(0.001) == []                     # the next SYNC was handled meanwhile
    late = s.step(0.0016)                           # 2.6 ms after the first SYNC
    assert {m.data[-1] for m in late} == {first}
    late = s.step(0.001)
    assert {m.data[-1] for m in late} == {second}
    assert s.node.stats.syncs_served == 2


def test_stuck_encoder_freezes_its_count(setup) -> None:
    s = started(setup(faults=FaultParams(stuck_encoder_after_s=0.05)))
    for _ in range(60):
        s.cycle(spool_m=(0.5e-3,))
    frozen = s.rig.encoder.read().counts
    for _ in range(50):
        s.cycle(spool_m=(0.5e-3,))
    assert s.rig.encoder.read().counts == frozen
    assert s.node.plant.state.x1 > frozen * 1e-6 + 0.005     # the piston itself moved on


def test_noisy_pressure_adds_its_std(setup) -> None:
    def residuals(extra_pa: float) -> list[float]:
        s = started(setup(faults=FaultParams(noisy_pressure_pa=extra_pa, seed=3)))
        out = []
        for _ in range(300):
            s.cycle()
            out.append(s.rig.pressures.read().pressure_a_pa - s.node.plant.state.x3)
        return out

    assert statistics.pstdev(residuals(0.0)) < 20
    assert statistics.pstdev(residuals(3000.0)) == pytest.approx(3000, rel=0.2)


def test_stuck_valve_freezes_the_spool(setup) -> None:
    s = started(setup(faults=FaultParams(stuck_valve_after_s=0.02)))
    for _ in range(30):
        s.cycle(spool_m=(0.0,))
    for _ in range(30):
        s.cycle(spool_m=(0.5e-3,))
    assert s.node.plant.state.spool_m == (0.0,)
    assert s.rig.valves[0].latest.spool_actual_m == 0.0
    assert abs(s.node.plant.state.x1) < 1e-3


def test_heartbeat_silence_stops_the_devices_heartbeats(setup) -> None:
    s = started(setup(heartbeat_period_s=0.05, faults=FaultParams(heartbeat_silence_after_s=0.2)))
    heartbeats = set(s.rig.protocol.ids.heartbeat.values())
    idle = [m for _ in range(6) for m in s.step(0.05) if m.arbitration_id in heartbeats]
    assert len(idle) >= 12                         # counted from the model's start, not power-on
    s.cycle(spool_m=(0.0,))                        # the rig enables the valve: the model (and the fault's clock) starts
    before = [m for _ in range(4) for m in s.step(0.05) if m.arbitration_id in heartbeats]
    after = [m for _ in range(6) for m in s.step(0.05) if m.arbitration_id in heartbeats]
    assert len(before) >= 9 and after == []
    counter, _ = s.cycle()
    assert s.rig.encoder.fresh(counter)            # the PDOs go on


# -- bus faults: a device bus-off, a babbling node ------------------------------------------------------
def _encoder_ids(protocol: CanProtocol) -> set[int]:
    node = protocol.node_ids.encoder
    return {0x180 + node, 0x700 + node, 0x080 + node, 0x580 + node}


def _sdo_read_request(node: int) -> can.Message:
    return can.Message(arbitration_id=0x600 + node, data=bytes((0x40, 0x00, 0x10, 0, 0, 0, 0, 0)),
                       is_extended_id=False)   # upload 0x1000:00


def test_bus_off_silences_every_id_of_the_device_then_it_boots_back_pre_operational(setup) -> None:
    faults = FaultParams(bus_off_after_s=0.02, bus_off_for_s=0.5, bus_off_device="encoder")
    s = started(setup(heartbeat_period_s=0.05, faults=faults))
    encoder_ids, node = _encoder_ids(s.rig.protocol), s.rig.protocol.node_ids.encoder
    for _ in range(30):
        s.cycle(spool_m=(0.0,))
    assert s.node.faults.bus_off
    s.rig.frames.clear()
    s.rig.port.send(_sdo_read_request(node))
    s.rig.nmt.start()                                      # not heard either: it stays where it was
    for _ in range(40):
        counter, _ = s.cycle(spool_m=(0.0,))
        s.step(0.01)
    assert encoder_ids.isdisjoint(ids_of(s.rig.frames))   # no TPDO, heartbeat, EMCY or SDO answer
    assert s.rig.pressures.fresh(counter)                  # the others go on
    assert s.node.stats.bus_off_lost > 0                   # its heartbeats, the SDO request
    back = [m for m in s.step(0.5) if m.arbitration_id == 0x700 + node]
    assert back and back[0].data == bytes((NmtState.BOOT_UP,))   # CiA 301: the boot-up message first
    assert s.node.nmt_state["encoder"] == NmtState.PRE_OPERATIONAL
    counter, _ = s.cycle(spool_m=(0.0,))
    assert not s.rig.encoder.fresh(counter)               # pre-operational: no PDO until NMT start
    s.rig.nmt.start()
    s.step()
    counter, _ = s.cycle(spool_m=(0.0,))
    assert s.rig.encoder.fresh(counter)
    s.rig.port.send(_sdo_read_request(node))
    assert 0x580 + node in ids_of(s.step())               # and SDO answers again


def test_a_valve_bus_off_goes_safe_by_its_own_watchdogs(setup) -> None:
    faults = FaultParams(bus_off_after_s=0.01, bus_off_device="valve_a")   # never back
    s = started(setup(rpdo_deadline_s=0.01, faults=faults))
    for _ in range(20):
        s.rig.heartbeat()
        s.cycle(spool_m=(1.0e-3,))
    assert s.node.valves[0].command_m == 1.0e-3 or s.node.faults.bus_off
    for _ in range(30):
        s.rig.heartbeat()
        s.cycle(spool_m=(1.0e-3,))
    valve = s.node.valves[0]
    assert valve.command_m == 0.0 and valve.safe_reason == "rpdo_deadline"   # its setpoints no longer reach it
    assert s.node.stats.setpoints_ignored == 0 and s.node.stats.bus_off_lost >= 30


@pytest.mark.parametrize("lockstep", [True, False])
def test_a_babbling_node_floods_its_id_at_its_rate_of_model_time(setup, lockstep: bool) -> None:
    s = started(setup(lockstep=lockstep, faults=FaultParams(babbling_id=0x010, babbling_rate_hz=3000.0)))
    quiet = [m for _ in range(20) for m in s.step(1e-3) if m.arbitration_id == 0x010]
    assert quiet == []                                     # from the model's start (the rig's arming) on
    s.rig.frames.clear()
    for _ in range(200):
        s.cycle(spool_m=(0.0,))
    s.step()
    babble = [m for m in s.rig.frames if m.arbitration_id == 0x010]
    assert len(babble) == s.node.stats.babbled == s.node.faults.babbled == int(s.node.plant.t_s * 3000.0)
    assert len(babble) == pytest.approx(0.2 * 3000.0, abs=10)
    assert not any(m.is_extended_id for m in babble) and all(len(m.data) == 8 for m in babble)


def test_the_babble_after_a_stall_is_bounded_not_a_burst_of_everything_missed(setup) -> None:
    s = started(setup(faults=FaultParams(babbling_id=0x010, babbling_rate_hz=10_000.0)))
    s.cycle(spool_m=(0.0,))
    burst = [m for m in s.step(0.5) if m.arbitration_id == 0x010]   # half a second held up
    assert 0 < len(burst) <= 100


@pytest.mark.parametrize("fault", [{"babbling_id": 0x001}, {"babbling_id": 0x080}, {"babbling_rate_hz": 0.0},
                                   {"bus_off_device": "compressor"}, {"bus_off_for_s": -1.0}])
def test_bus_fault_parameters_out_of_bounds_are_refused(fault) -> None:
    with pytest.raises(ValueError, match=next(iter(fault))):
        FaultParams(**fault)


# -- lockstep ----------------------------------------------------------------------------------------------
def test_lockstep_advances_one_period_per_sync_and_not_otherwise(setup) -> None:
    s = started(setup(lockstep=True, period_s=2e-3))
    s.cycle(spool_m=(0.5e-3,), dt_s=0.1)           # this cycle's setpoint enables the valve: the model starts
    assert s.node.plant.t_s == 0.0                 # the first SYNC after it will sample t = 0, as rig simulate does
    s.cycle(spool_m=(0.5e-3,), dt_s=0.1)
    # Its setpoint prepared the next answer: the plant is at the next SYNC's model time already.
    assert s.node.plant.t_s == pytest.approx(2e-3, abs=1e-12)
    for _ in range(25):
        s.cycle(spool_m=(0.5e-3,), dt_s=0.1)       # wall time runs far ahead of the model
    assert s.node.plant.t_s == pytest.approx(26 * 2e-3, abs=1e-12)
    s.step(1.0)
    assert s.node.plant.t_s == pytest.approx(26 * 2e-3, abs=1e-12)
    assert s.node.stats.syncs_prepared == 26


# -- robustness ---------------------------------------------------------------------------------------------
def test_malformed_and_unknown_frames_are_counted_not_raised(setup) -> None:
    s = started(setup())
    sync_id = s.rig.protocol.ids.sync
    bad = [
        can.Message(arbitration_id=0x555, data=b"\x01", is_extended_id=False),
        can.Message(arbitration_id=sync_id, data=b"\x01\x02", is_extended_id=False),
        can.Message(arbitration_id=sync_id, data=b"\x00", is_extended_id=False),     # counter 0: outside 1..240
        can.Message(arbitration_id=sync_id, data=b"", is_extended_id=False, is_remote_frame=True),
        can.Message(arbitration_id=0x123, is_error_frame=True),
        can.Message(arbitration_id=sync_id, data=b"\x01", is_extended_id=True),
        can.Message(arbitration_id=s.rig.protocol.ids.nmt, data=b"\x01", is_extended_id=False),
    ]
    for msg in bad:
        s.rig.port.send(msg)
    emcy = s.step()                                 # only the SYNC of DLC 2 is answered: EMCY 0x8240 from each
    assert sorted(ids_of(emcy)) == sorted(s.rig.protocol.ids.emcy[r] for r in ("encoder", "pressures", "valve_a"))
    assert {e.error_code for e in s.rig.emcy.events} == {0x8240}
    health = s.node.health
    assert (health.unknown_id, health.wrong_dlc, health.out_of_range, health.remote_frames,
            health.error_frames) == (2, 2, 1, 1, 1)
    counter, _ = s.cycle()
    assert s.rig.encoder.fresh(counter)


@pytest.mark.slow   # wall clock: on a machine shared with other test runs a thread can wait 100 ms for the GIL
def test_run_loop_answers_in_real_time(setup) -> None:
    """The node's own loop on the wall clock, in a thread: 45 of 50 SYNCs answered within 0.1 s and the
    model within 0.5 s of the 1 s run (idle machine: answers in ~0.2 ms, the model within ~1 ms). The
    same answering on a controlled clock is the fast tests above (FakeClock) and the lockstep ones."""
    s = setup()
    s.node.clock = time.perf_counter
    worker = threading.Thread(target=s.node.run, kwargs={"duration_s": 1.0})
    worker.start()
    try:
        s.rig.nmt.start()
        s.rig.valves[0].send_setpoint(0.0, enable=True)    # the model clock starts with the valve
        answered = 0
        for _ in range(50):
            counter = s.rig.sync.send()
            s.rig.router.receive_until(s.rig.port, time.monotonic() + 0.1,
                                       lambda: s.rig.encoder.fresh(counter) and s.rig.pressures.fresh(counter))
            answered += s.rig.encoder.fresh(counter) and s.rig.pressures.fresh(counter)
            time.sleep(0.002)
    finally:
        worker.join(timeout=5)
    assert not worker.is_alive()
    assert answered >= 45
    assert 0.5 < s.node.plant.t_s < 1.5            # the model kept pace with the wall clock
