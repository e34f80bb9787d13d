"""The control loop: one cycle as DESIGN.md draws it, for every mode.

    1 trigger (SYNC)  2 collect  3 estimate  4 control  5 safety  6 send  7 log

`rig simulate` runs it with a SimulatedClock and the in-process plant,
`rig run` with the WallClock and the CAN devices; nothing here knows which.
Deadlines are absolute: a late wake-up is recorded and the missed deadlines
are skipped (hold, never burst).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

from controllers.trajectories import ApproachLimits, approach
from controllers.types import Command, Controller, Reference, State, Trajectory
from logs.record import CanFrame, CycleRecord, Event, EventLevel, LoopState
from logs.sink import Sink
from rig.clock import Clock
from rig.estimation import StateEstimation
from rig.rig_io import BusInUseError, RigIO, RigIOError, Sample
from rig.safety import SafetySupervisor


@dataclass(frozen=True)
class LoopSettings:
    """The loop's numbers; their defaults live in the config (`loop.*`), rig.build maps them."""

    period_s: float
    duration_s: float
    sensor_wait_s: float
    overrun_trip_after: int            # consecutive overruns that trip; 0 = only count
    arm_fresh_cycles: int              # fresh sensor cycles required before the valve is commanded
    arm_timeout_s: float = 2.0
    # Before tracking, move from where the piston is to the trajectory's start within these limits;
    # approach_enabled=False refuses to start away from it instead (rig run --no-approach).
    approach: ApproachLimits = ApproachLimits()
    approach_enabled: bool = True
    viscous_per_mass: float = 0.0      # Kf/M: the approach's omega, like the trajectory's


@dataclass
class LoopResult:
    records: list[CycleRecord]
    events: list[Event]
    trip: str | None
    final_state: LoopState
    cycles: int
    overruns: int
    wall_s: float


class StopRequest:
    """Set from a signal handler or an e-stop source; the loop polls it once per cycle."""

    def __init__(self) -> None:
        self.reason: str | None = None

    def request(self, reason: str) -> None:
        if self.reason is None:   # the first reason wins; a second Ctrl-C changes nothing
            self.reason = reason


def slots_missed(woke_s: float, deadline_s: float, period_s: float) -> tuple[int, float]:
    """(slots to skip, lateness in the slot that runs) for a wake-up at woke_s.

    Woken a whole period late or more (a VM stall), the loop skips to the current slot
    instead of running the missed ones back to back: hold, never burst.
    """
    lateness = woke_s - deadline_s
    if lateness < period_s:
        return 0, lateness
    skipped = int(lateness // period_s)
    return skipped, lateness - skipped * period_s


class RigLoop:
    def __init__(
        self,
        io: RigIO,
        clock: Clock,
        controller: Controller,
        trajectory: Trajectory,
        estimation: StateEstimation,
        safety: SafetySupervisor,
        settings: LoopSettings,
        sinks: Sequence[Sink] = (),
        stop: StopRequest | None = None,
        keep_records: bool = True,
    ) -> None:
        """sinks: every cycle, event and statistic goes to each, in order (MCAP writer, live view,
        progress lines, ...); keep_records also keeps the cycles in `records` (summaries, tests)."""
        self.io = io
        self.clock = clock
        self.controller = controller
        self.trajectory = trajectory
        self.estimation = estimation
        self.safety = safety
        self.settings = settings
        self.sinks = tuple(sinks)
        self.stop = stop or StopRequest()
        self.keep_records = keep_records
        self.records: list[CycleRecord] = []
        self.events: list[Event] = []
        self.state = LoopState.CONFIGURE
        self._t0 = 0.0
        self._overruns = 0
        self._finished = False            # the last Command said the controller is done
        self._sensor_wait_s = 0.0
        self._unlogged_frames: list[CanFrame] = []   # bring-up's and arming's frames: logged with the first cycle's record

    # ------------------------------------------------------------------ public

    @property
    def overruns(self) -> int:
        """Overruns so far, skipped slots included."""
        return self._overruns

    def run(self) -> LoopResult:
        wall_start = time.perf_counter()
        trip = self._refuse_before_start()
        if trip is None:
            try:
                self._t0 = self.clock.now()
                self.io.configure(self._t0)
                self._set_state(LoopState.ARM, "devices found")
                cycle, first_deadline, measured_m = self._arm()
                trip = self._track_from(measured_m, cycle, first_deadline)
            except BusInUseError:
                raise   # nothing ran and nothing was sent: a refusal to start, not a trip of a run
            except RigIOError as exc:
                trip = f"devices: {exc}"
            except Exception as exc:  # a bug of ours must still leave the valve safe
                self.io.make_safe()
                self._event(EventLevel.ERROR, "trip.internal", f"internal error: {exc!r}")
                raise
        self.io.make_safe()
        self._log_safe_command(LoopState.FAULT if trip is not None else LoopState.STOP)
        if trip is not None:
            self._set_state(LoopState.FAULT, trip, kind="trip", level=EventLevel.ERROR)
        else:
            done = "motion complete" if self._finished else "trajectory complete"
            self._set_state(LoopState.STOP, done)
        return LoopResult(
            records=self.records, events=self.events, trip=trip, final_state=self.state,
            cycles=len(self.records), overruns=self._overruns, wall_s=time.perf_counter() - wall_start,
        )

    # --------------------------------------------------------------- states

    def _refuse_before_start(self) -> str | None:
        reason = self.safety.refuse_trajectory(self.trajectory)
        return f"refused before start: {reason}" if reason else None

    def _arm(self) -> tuple[int, float, float]:
        """Reset latched valve faults, enable the valves at their safe setpoint and wait for fresh
        sensors (never command blind); returns the next cycle, its deadline and the measured position."""
        period = self.settings.period_s
        faulted = self.io.reset_faults()
        self._event(EventLevel.WARNING if faulted else EventLevel.INFO, "arm.fault_reset",
                    "valve fault reset sent (control word)"
                    + (f": valve {', '.join(faulted)} had latched a fault" if faulted else ""))
        self.io.arm(self.clock.now())
        fresh = 0
        cycle = 0
        deadline = self.clock.now()
        give_up = deadline + self.settings.arm_timeout_s
        while fresh < self.settings.arm_fresh_cycles:
            if self.stop.reason:
                raise RigIOError(f"stopped while arming: {self.stop.reason}")
            self.clock.wait_until(deadline)
            self.io.trigger(cycle, deadline)
            sample = self.io.collect(cycle, deadline + self.settings.sensor_wait_s)
            self._unlogged_frames += sample.frames
            fresh = fresh + 1 if sample.fresh_position and self._pressures_fresh(sample) else 0
            self.estimation.observe(deadline - self._t0, sample)
            cycle += 1
            deadline += period
            if deadline > give_up:
                raise RigIOError(
                    f"sensors not fresh within {self.settings.arm_timeout_s:g} s of arming "
                    f"(last: encoder {'fresh' if sample.fresh_position else 'missing'}, "
                    f"pressure {'fresh' if sample.fresh_pressure else 'missing'})"
                )
        return cycle, deadline, sample.position_m   # the next slot of the same grid

    def _pressures_fresh(self, sample: Sample) -> bool:
        return sample.fresh_pressure or not self.estimation.needs_pressures

    # --------------------------------------------------------------- cycles

    def _track_from(self, measured_m: float, cycle: int, deadline: float) -> str | None:
        """The approach from the measured position to the trajectory's start (if needed), then tracking."""
        settings, period = self.settings, self.settings.period_s
        start_m = self.trajectory.sample(0.0).theta1
        # A reference that does not know its start (nan: a commissioning motion) starts where the piston is.
        move = None if math.isnan(start_m) else approach(measured_m, start_m, settings.approach, settings.viscous_per_mass)
        self.controller.reset()
        self.safety.reset()
        if move is not None and not settings.approach_enabled:
            return (f"refused before start: the piston is at {measured_m:+.4f} m, the trajectory starts at "
                    f"{start_m:+.4f} m (no approach: --no-approach or trajectory.approach.enabled false)")
        if move is not None:
            cycles = math.ceil(move.duration_s / period - 1e-9)
            self._set_state(LoopState.APPROACH, f"from {measured_m:+.4f} m to {start_m:+.4f} m in {cycles * period:.2f} s")
            trip, cycle, deadline = self._run_cycles(cycle, deadline, move, cycles, LoopState.APPROACH)
            if trip is not None:
                return trip
        self._set_state(LoopState.RUN, "sensors fresh, tracking starts" if move is None else "at the start, tracking starts")
        cycles = int(round(settings.duration_s / period)) + 1
        return self._run_cycles(cycle, deadline, self.trajectory, cycles, LoopState.RUN)[0]

    def _run_cycles(self, first_cycle: int, start: float, reference: Trajectory, n_cycles: int,
                    state: LoopState) -> tuple[str | None, int, float]:
        """n_cycles on the grid from `start`, following `reference` from its t = 0.

        Records carry the tracking time: an approach's cycles end at t = -period, tracking starts
        at 0. Returns the trip (or None), the next cycle number and its deadline.
        """
        settings = self.settings
        period = settings.period_s
        clock, sinks = self.clock, self.sinks
        perf = time.perf_counter
        consecutive_overruns = 0
        t_origin = -n_cycles * period if state is LoopState.APPROACH else 0.0
        k = 0
        while k < n_cycles:
            deadline = start + k * period
            woke = clock.wait_until(deadline)
            skipped, lateness = slots_missed(woke, deadline, period)
            if skipped:
                self._overruns += skipped
                self._event(EventLevel.WARNING, "overrun.skip",
                            f"woke {(woke - deadline) * 1e3:.2f} ms late: skipped {skipped} cycle(s)")
                k += skipped
                deadline = start + k * period
                if k >= n_cycles:
                    break
            t = k * period
            started = perf()
            record, frames, trip = self._cycle(first_cycle + k, t, t + t_origin, deadline, lateness, reference)
            if state is not LoopState.RUN:
                record.t_s += t_origin
                record.state = int(state)
            # The cycle's own work on the wall clock (even when the loop's clock is simulated),
            # without the wait for the devices' answers (that is I/O: the frame ages show it).
            elapsed = perf() - started
            record.compute_s = elapsed - self._sensor_wait_s
            # On either clock: the cycle, waits included, ran past the next slot.
            overrun = woke + elapsed > deadline + period
            if overrun:
                self._overruns += 1
                consecutive_overruns += 1
                record.overrun = True
            else:
                consecutive_overruns = 0
            if self._unlogged_frames:
                frames, self._unlogged_frames = [*self._unlogged_frames, *frames], []
            for sink in sinks:
                sink.write_cycle(record, frames)
            if self.keep_records:
                self.records.append(record)
            if trip is None:
                trip = _sink_failure(sinks)
            if trip is None and settings.overrun_trip_after and consecutive_overruns >= settings.overrun_trip_after:
                trip = f"{consecutive_overruns} consecutive overruns (loop.overrun_trip_after = {settings.overrun_trip_after})"
            if trip is not None:
                return trip, first_cycle + k + 1, start + (k + 1) * period
            if state is LoopState.RUN and self._finished:
                # a commissioning motion that has what it came for ends the run early
                return None, first_cycle + k + 1, start + (k + 1) * period
            k += 1
        return None, first_cycle + k, start + k * period

    def _cycle(self, cycle: int, t: float, t_control: float, deadline: float, lateness: float,
               trajectory: Trajectory) -> tuple[CycleRecord, Sequence[CanFrame], str | None]:
        """t: the reference's own time (an approach move's, then the trajectory's, each from 0);
        t_control: the tracking time, which runs on across the approach -> run switch. The
        controller keeps timed state through the switch (observer, integrators, rest timers):
        handing it a time that jumps back by the approach's length froze or ran them backwards."""
        io, perf = self.io, time.perf_counter
        triggering = perf()
        io.trigger(cycle, deadline)                                              # 1
        waiting = perf()
        sample = io.collect(cycle, deadline + self.settings.sensor_wait_s)        # 2
        self._sensor_wait_s = perf() - waiting
        io_out = waiting - triggering
        collected = self.clock.now()
        estimating = perf()
        state = self.estimation.estimate(deadline - self._t0, sample)            # 3
        reference = trajectory.sample(t)
        command = self.controller.update(t_control, state, reference)             # 4
        self._finished = command.finished
        control_s = perf() - estimating
        trip = (
            self.stop.reason
            or io.fault(deadline)
            or self.safety.check(state, reference, sample.fresh_position, sample.fresh_pressure,
                                 self.estimation.needs_pressures,
                                 sample.position_m if sample.fresh_position else math.nan)
        )                                                                         # 5
        sending = perf()
        if trip is None:
            sent = self.safety.clamp(command.spool_m)
            io.send(sent, deadline)                                               # 6
        else:
            io.make_safe()
            sent = tuple(0.0 for _ in command.spool_m)
        io_out += perf() - sending
        record = _record(cycle, t, reference, state, sample, command, sent, lateness, collected)
        record.io_out_s = io_out
        record.control_s = control_s
        return record, sample.frames, trip                                        # 7 (by the caller)

    def _log_safe_command(self, state: LoopState) -> None:
        """The frames of the safe command go into the log as one last record (sent = 0)."""
        frames, self._unlogged_frames = [*self._unlogged_frames, *self.io.take_frames()], []
        if not self.sinks or not frames:
            return
        last = self.records[-1] if self.records else None
        record = CycleRecord(
            cycle=last.cycle + 1 if last else 0, t_s=last.t_s + self.settings.period_s if last else 0.0,
            sent_a_m=0.0, sent_b_m=0.0 if self.io.valve_count > 1 else math.nan, state=int(state),
        )
        for sink in self.sinks:
            sink.write_cycle(record, frames)

    # --------------------------------------------------------------- events

    def _set_state(self, state: LoopState, why: str, kind: str = "state", level: EventLevel = EventLevel.INFO) -> None:
        self.state = state
        self._event(level, kind, f"{state.name}: {why}")

    def _event(self, level: EventLevel, kind: str, message: str) -> None:
        event = Event(t_s=self.clock.now() - self._t0, level=level, kind=kind, message=message)
        self.events.append(event)
        for sink in self.sinks:
            sink.write_event(event)


def _sink_failure(sinks: Sequence[Sink]) -> str | None:
    """The first sink's reason to stop (the log must never be lost silently)."""
    for sink in sinks:
        failed = sink.failed
        if failed:
            return f"log: {failed}"
    return None


def _record(
    cycle: int, t: float, ref: Reference, state: State, sample: Sample,
    command: Command, sent: tuple[float, ...], lateness: float, now: float,
) -> CycleRecord:
    spool = command.requested_spool_m
    actual = sample.spool_actual_m
    two = len(spool) > 1
    return CycleRecord(
        cycle=cycle, t_s=t,
        theta1_m=ref.theta1, theta2_mps=ref.theta2, theta3_mps2=ref.theta3, omega=ref.omega,
        position_m=state.x1, velocity_mps=state.x2, acceleration_mps2=state.a,
        pressure_a_pa=state.x3, pressure_b_pa=state.x4, pressure_supply_pa=sample.pressure_supply_pa,
        true_position_m=sample.true_position_m, true_velocity_mps=sample.true_velocity_mps,
        command_a_m=spool[0], command_b_m=spool[1] if two else math.nan,
        sent_a_m=sent[0], sent_b_m=sent[1] if two else math.nan,
        spool_actual_a_m=actual[0] if actual else math.nan,
        spool_actual_b_m=actual[1] if len(actual) > 1 else math.nan,
        breakaway=command.breakaway, correction=command.correction,
        lateness_s=lateness,
        age_encoder_s=now - sample.position_time_s,
        age_pressure_s=now - sample.pressure_time_s,
        age_valve_s=now - sample.valve_time_s,
        frames_received=sample.frames_received, frames_missing=sample.frames_missing,
        position_lag_s=sample.position_lag_s if sample.fresh_position else math.nan,
    )
