"""The composition root: config sections to the domain objects of the other rooms, and the loop of every mode.

The only place that maps the config: `rig_loop(config, io, clock, sinks=...)` makes the loop
that `rig simulate`, `rig run`, the benchmarks and the tests run, around whichever devices
(`simulated_rig`, `can_rig`), clock and sinks (`sinks(config, mode, ...)`) the mode brings.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from controllers.estimator import EstimatorParams, build_estimator
from controllers.friction import FrictionCompensationParams
from controllers.observer import ForceObserverParams, observer_bandwidth
from controllers.registry import ControllerSettings, build_controller, build_trajectory
from controllers.trajectories import ApproachLimits
from controllers.types import Controller, CylinderParams, Trajectory, ValveLayout
from controllers.valve_compensation import ValveCompensation, ValveCompensationParams
from logs.record import Event, EventLevel
from logs.sink import Sink, SinkSet
from plant_emulator.friction import FrictionParams
from plant_emulator.model import PlantParams, PlantState
from plant_emulator.plant import Plant
from plant_emulator.sensors import SensorModel, SensorParams
from plant_emulator.valve import ValveParams
from rig import config as cfg
from rig.clock import Clock
from rig.config import ConfigError
from rig.estimation import SensorEstimation, StateEstimation, TruthEstimation
from rig.loop import LoopSettings, RigLoop, StopRequest
from rig.process import warm_up_plant
from rig.rig_io import RigIO
from rig.safety import SafetyLimits, SafetySupervisor
from rig.sim_io import SimulatedRig

if TYPE_CHECKING:   # python-can and cantools are imported by the modes that use a bus only
    from drivers.protocol import NodeIds
    from rig.can_io import CanRig


def cylinder_params(plant: cfg.Plant) -> CylinderParams:
    """The cylinder as a model knows it (the controller's from plant.*, the truth from true_plant())."""
    bore_area = math.pi * plant.bore_m**2 / 4
    rod_area = math.pi * plant.rod_m**2 / 4
    return CylinderParams(
        mass_kg=plant.mass_kg,
        area_a_m2=bore_area,
        area_b_m2=bore_area - rod_area,
        stroke_m=plant.stroke_m,
        dead_length_m=plant.dead_length_m,
        supply_pa=plant.supply_pa,
        exhaust_pa=plant.exhaust_pa,
        temperature_k=plant.temperature_k,
        discharge_coefficient=plant.discharge_coefficient,
        heat_ratio=plant.heat_ratio,
        gas_constant=plant.gas_constant_jpkgk,
        viscous_nspm=plant.friction.viscous_nspm,
        port_width_a_m=plant.valve.port_width_m,
        port_width_b_m=plant.valve.port_width_b_m or plant.valve.port_width_m,
        max_spool_m=plant.valve.max_spool_m,
        layout=ValveLayout(plant.valve.layout),
    )


def plant_params(plant: cfg.Plant) -> PlantParams:
    friction = plant.friction
    valve = plant.valve
    return PlantParams(
        cylinder=cylinder_params(plant),
        friction=FrictionParams(
            static_n=friction.static_n,
            coulomb_n=friction.coulomb_n,
            static_profile=tuple((x, f) for x, f in friction.static_profile) if friction.static_profile else None,
            coulomb_profile=tuple((x, f) for x, f in friction.coulomb_profile) if friction.coulomb_profile else None,
        ),
        valve=ValveParams(
            time_constant_s=valve.time_constant_s,
            null_offset_m=valve.null_offset_m,
            dead_band_m=valve.dead_band_m,
        ),
    )


def initial_state(plant: cfg.Plant) -> PlantState:
    init = plant.initial
    return PlantState(x1=init.position_m, x2=init.velocity_mps, x3=init.pressure_a_pa, x4=init.pressure_b_pa)


def sensor_params(sensors: cfg.Sensors) -> SensorParams:
    return SensorParams(
        encoder_resolution_m=sensors.encoder_resolution_m,
        encoder_zero_counts=sensors.encoder_zero_counts,
        pressure_offset_a_pa=sensors.pressure_offset_pa,
        pressure_offset_b_pa=sensors.pressure_offset_pa,
        pressure_offset_supply_pa=sensors.pressure_offset_pa,
        pressure_noise_a_pa=sensors.pressure_noise_pa,
        pressure_noise_b_pa=sensors.pressure_noise_pa,
        pressure_noise_supply_pa=sensors.pressure_noise_pa,
        seed=sensors.seed,
    )


def controller(config: cfg.RigConfig) -> Controller:
    c = config.controller
    settings = ControllerSettings(
        poles=tuple(c.poles),
        friction_compensation=c.friction_compensation or "off",
        friction=FrictionCompensationParams(kappa=c.kappa, x1max_m=c.x1max_m),
        observer=observer_params(config),
        hold_window_m=c.observer.hold_window_m,
        hold_enabled=c.observer.hold,
        law_params=c.law_params(),
        estimator=estimator_params(config),
    )
    try:
        law = build_controller(c.name, cylinder_params(config.plant), settings)
    except ValueError as exc:
        raise ConfigError(f"controller.name: {exc}") from None
    return with_valve_compensation(law, config.plant.valve)


def with_valve_compensation(law: Controller, valve: cfg.Valve) -> Controller:
    """The valve's known null offset and dead band (plant.valve.*, from rig commission) taken out of the command."""
    params = ValveCompensationParams(null_offset_m=valve.null_offset_m, dead_band_m=valve.dead_band_m)
    return ValveCompensation(law, params) if params.active else law


def observer_params(config: cfg.RigConfig) -> ForceObserverParams:
    """controller.observer.*; a null bandwidth is derived from the tracking poles and the loop period."""
    o, period, friction = config.controller.observer, config.loop.period_s, config.plant.friction
    bandwidth = o.bandwidth_rad_s or observer_bandwidth(tuple(config.controller.poles), period)
    fastest = max(abs(p) for p in config.controller.poles)
    if bandwidth < fastest:
        raise ConfigError(f"controller.observer.bandwidth_rad_s: {bandwidth:g} rad/s is slower than the fastest "
                          f"controller pole ({fastest:g} rad/s): the force estimate would lag the loop it corrects "
                          f"(null derives it from the poles)")
    try:
        return ForceObserverParams(sample_period_s=period, bandwidth_rad_s=bandwidth, model=o.model,
                                   static_n=_largest(friction.static_n, friction.static_profile),
                                   coulomb_n=_largest(friction.coulomb_n, friction.coulomb_profile))
    except ValueError as exc:
        raise ConfigError(f"controller.observer: {exc}") from None


def _largest(scalar: float, profile: list | None) -> float:
    return max(force for _, force in profile) if profile else scalar


def estimator_params(config: cfg.RigConfig) -> EstimatorParams:
    e = config.estimator
    if e.bandwidth_rad_s * config.loop.period_s >= 1.0:
        raise ConfigError(f"estimator.bandwidth_rad_s: {e.bandwidth_rad_s:g} rad/s must be below 1 / loop.period_s "
                          f"= {1.0 / config.loop.period_s:g} rad/s")
    fastest = max(abs(p) for p in config.controller.poles)
    if e.kind == "observer" and e.bandwidth_rad_s < fastest:
        # velocity and acceleration estimates slower than the error dynamics they feed: the law acts on a lag
        raise ConfigError(f"estimator.bandwidth_rad_s: {e.bandwidth_rad_s:g} rad/s is slower than the fastest "
                          f"controller pole ({fastest:g} rad/s): the estimates would lag the loop they feed "
                          f"(the default is 150 rad/s)")
    try:
        return EstimatorParams(kind=e.kind, sample_period_s=config.loop.period_s,
                               bandwidth_rad_s=e.bandwidth_rad_s, window=e.window)
    except ValueError as exc:
        raise ConfigError(f"estimator: {exc}") from None


def differentiator(config: cfg.RigConfig):
    """The rig's velocity/acceleration estimator from encoder position."""
    return build_estimator(estimator_params(config))


def trajectory(config: cfg.RigConfig) -> Trajectory:
    t = config.trajectory
    params: dict[str, Any] = {"duration_s": t.duration_s}
    viscous_per_mass = config.plant.friction.viscous_nspm / config.plant.mass_kg   # omega of (14), the model's Kf/M
    if t.kind in ("cosine", "sine"):
        params.update(amplitude_m=t.amplitude_m, period_s=t.period_s, offset_m=t.offset_m)
    elif t.kind == "point_to_point":
        params.update(start_m=t.start_m, end_m=t.end_m)
    elif t.kind == "segments":
        params = {"segments": t.segments}
    try:
        return build_trajectory(t.kind, viscous_per_mass=viscous_per_mass, **params)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"trajectory: {exc}") from None


def safety_limits(config: cfg.RigConfig) -> SafetyLimits:
    s = config.safety
    return SafetyLimits(
        soft_limits_m=s.soft_limits_m,
        braking_mps2=s.braking_mps2,
        following_error_m=s.following_error_m,
        stale_cycles=s.stale_cycles,
        pressure_range_pa=s.pressure_range_pa,
        max_spool_m=config.plant.valve.max_spool_m,
        cylinder_ends_m=(-0.5 * config.plant.stroke_m, 0.5 * config.plant.stroke_m),
    )


def loop_settings(config: cfg.RigConfig, trajectory: Trajectory, duration_s: float | None = None) -> LoopSettings:
    loop = config.loop
    run_for = duration_s if duration_s is not None else trajectory.duration_s + config.trajectory.hold_s
    return LoopSettings(
        period_s=loop.period_s,
        duration_s=run_for,
        sensor_wait_s=loop.sensor_wait_s,
        overrun_trip_after=loop.overrun_trip_after,
        arm_fresh_cycles=loop.arm_fresh_cycles,
        approach=approach_limits(config),
        approach_enabled=config.trajectory.approach.enabled,
        viscous_per_mass=config.plant.friction.viscous_nspm / config.plant.mass_kg,
    )


def approach_limits(config: cfg.RigConfig) -> ApproachLimits:
    a = config.trajectory.approach
    return ApproachLimits(max_velocity_mps=a.max_velocity_mps, max_acceleration_mps2=a.max_acceleration_mps2,
                          max_jerk_mps3=a.max_jerk_mps3, settle_s=a.settle_s, tolerance_m=a.tolerance_m)


# -- devices -------------------------------------------------------------------------------


def node_ids(nodes: cfg.Nodes) -> NodeIds:
    from drivers.protocol import NodeIds

    try:
        return NodeIds(rig=nodes.rig, encoder=nodes.encoder, pressures=nodes.pressures,
                       valve_a=nodes.valve_a, valve_b=nodes.valve_b)
    except ValueError as exc:
        raise ConfigError(f"can.nodes: {exc}") from None


def can_rig(config: cfg.RigConfig, clock: Clock | None = None) -> CanRig:
    """The rig's devices over the configured bus; clock: the loop's (its heartbeats count on it;
    None: the wall clock, for uses without a loop)."""
    from drivers.protocol import CanProtocol
    from rig.can_devices import can_devices
    from rig.can_io import CanRig, CanRigSettings

    protocol = CanProtocol(node_ids(config.can.nodes))
    return CanRig(protocol, CanRigSettings(
        bus=config.can.bus_kwargs(),
        layout=ValveLayout(config.plant.valve.layout),
        encoder_zero_counts=config.calibration.encoder_zero_counts,
        heartbeat_timeout_s=config.safety.heartbeat_timeout_s,
        heartbeat_period_s=config.can.heartbeat_period_s,
        lockstep=config.loop.lockstep,
        sdo_timeout_s=config.devices.sdo_timeout_s,
        master_listen_s=master_listen_s(config),
        period_s=config.loop.period_s,
        max_bus_load=config.safety.max_bus_load,
    ), can_devices(config, protocol), clock)


def master_listen_s(config: cfg.RigConfig) -> float:
    """How long a master listens for another one before its first frame: can.master_listen_s, by
    default two heartbeat periods (a master that runs is heard at once by its SYNCs; one between
    runs or in bring-up by its heartbeat, NMT commands or SDO requests)."""
    chosen = config.can.master_listen_s
    return 2.0 * config.can.heartbeat_period_s if chosen is None else chosen


def simulated_rig(config: cfg.RigConfig, duration_s: float | None = None) -> SimulatedRig:
    """The true plant in-process, with ideal or modelled sensors (simulate.sensors); its integrator
    kernel by simulate.plant_kernel (auto: plant_emulator.plant.RentOrBuy over this run's length)."""
    true_plant = config.true_plant()
    params, initial = plant_params(true_plant), initial_state(true_plant)
    substep_s = config.simulate.substep_s
    kernel = config.simulate.plant_kernel
    if kernel == "numba":
        warm_up_plant(params, initial, substep_s, config.loop.period_s)   # not inside the timed run
    plant = Plant(params, initial, substep_s=substep_s, kernel=kernel, run_length_s=run_length_s(config, duration_s))
    sensors = None
    if config.simulate.sensors == "modelled":
        sensors = SensorModel(sensor_params(config.emulator.sensors))
    return SimulatedRig(
        plant, sensors,
        encoder_zero_counts=config.calibration.encoder_zero_counts,   # the rig's belief, as on a bus
        encoder_resolution_m=config.emulator.sensors.encoder_resolution_m,
    )


def run_length_s(config: cfg.RigConfig, duration_s: float | None = None) -> float:
    """Simulated seconds a run of the configured case lasts at most (duration_s overrides)."""
    return duration_s if duration_s is not None else config.trajectory.length_s() + config.trajectory.hold_s


# -- the sinks -------------------------------------------------------------------------------

# How each mode writes its MCAP log: another process (a real-time loop: the writer stalls for
# milliseconds on a chunk), in this process as it runs, or all at once when the run ends (rig simulate:
# no deadline, and the loop stays as fast as the CPU allows).
LOG_WRITING = {"run": "process", "simulate": "after", "commission": "in_process"}


def sinks(config: cfg.RigConfig, mode: str, *, log_path: Path | None = None, live_view: bool = False,
          extra: Sequence[Sink] = ()) -> SinkSet:
    """The sinks of one run of every mode (run, simulate, commission-STEP; test cases and the service
    run these): the MCAP log at log_path (None: no log) opened with the config, calibration and version
    and the widened safety limits as its first events, the live Rerun view, then `extra` (the mode's
    progress lines, the service's live stream). The caller closes the set (`SinkSet.close`)."""
    from logs.writer import DeferredLog
    from rig.run_log import open_run_log

    writing = LOG_WRITING.get(mode.split("-", 1)[0])
    if writing is None:
        raise ValueError(f"unknown mode {mode!r} (a log is written for {', '.join(LOG_WRITING)})")
    log: Sink | None = None
    if log_path is not None:
        path = log_path
        if writing == "after":
            log = DeferredLog(lambda: open_run_log(config, path, mode, in_process=True))
        else:
            log = open_run_log(config, path, mode, in_process=writing == "in_process")
        for line in config.widened_limits():
            log.write_event(Event(0.0, EventLevel.WARNING, "safety.widen", line))
    chosen: list[Sink] = [log] if log is not None else []
    if live_view:
        from logs.live import LiveView

        try:
            chosen.append(LiveView(application_id=f"rig-{mode}"))
        except BaseException:
            SinkSet(chosen).close()   # the log opened, nothing ran: an empty log, closed
            raise
    return SinkSet([*chosen, *extra], log=log, log_path=log_path)


# -- the loop --------------------------------------------------------------------------------


class Motion(Controller, Trajectory, Protocol):
    """A commissioning motion: its own controller and reference (rig.commission.motions)."""


def estimation(config: cfg.RigConfig, io: RigIO) -> StateEstimation:
    """The plant's truth for a simulated rig with ideal sensors (the paper's full-state feedback);
    otherwise what sensors allow: velocity and acceleration from the encoder."""
    if isinstance(io, SimulatedRig) and io.sensors is None:
        return TruthEstimation()
    return SensorEstimation(differentiator(config))


def rig_loop(
    config: cfg.RigConfig, io: RigIO, clock: Clock, *, sinks: Sequence[Sink] = (),
    stop: StopRequest | None = None, duration_s: float | None = None,
    motion: Motion | None = None, soft_limits_m: tuple[float, float] | None = None,
) -> RigLoop:
    """The loop of every mode: controller, trajectory, estimation, safety and timing from the config,
    around the mode's devices, clock and sinks. duration_s overrides the trajectory's length plus hold.

    motion: a commissioning motion, which is its own controller and reference (and lasts its own
    duration_s); soft_limits_m: the stroke search's wider limits instead of safety.soft_limits_m."""
    limits = safety_limits(config)
    if soft_limits_m is not None:
        limits = replace(limits, soft_limits_m=soft_limits_m, cylinder_ends_m=(-math.inf, math.inf))   # zero unknown
    law: Controller = controller(config) if motion is None else motion
    reference: Trajectory = trajectory(config) if motion is None else motion
    if motion is not None and duration_s is None:
        duration_s = motion.duration_s
    return RigLoop(
        io=io, clock=clock, controller=law, trajectory=reference,
        estimation=estimation(config, io), safety=SafetySupervisor(limits, _refusal_hint(config, limits, motion)),
        settings=loop_settings(config, reference, duration_s), sinks=sinks, stop=stop,
    )


def _refusal_hint(config: cfg.RigConfig, limits: SafetyLimits, motion: Motion | None) -> Callable[[], str] | None:
    """For the config's own trajectory: the --set that would fit the limits, named in a refusal."""
    if motion is not None:
        return None
    from rig.trajectory_fit import refusal_hint

    return lambda: refusal_hint(config, limits.soft_limits_m)
