# Each fault the plant emulator injects (plant_emulator/faults.py, `rig emulate --fault`), with the
# trip the rig must make and the valve's safe command checked on the bus in each case's log.
#   rig test plans/faults.yaml --target emulator
# Faults need the emulator: with --target sim every case is skipped (and rig test says so).
name: faults
description: every injected fault ends in the expected trip, the valve safe, nothing crashed
config: ../configs/paper.yaml
criteria:
  safe_command: true            # the last setpoint the rig sent each valve: amplifier disabled, spool 0
scenarios:
  - name: stuck_encoder
    description: the encoder repeats its last count from 0.5 s on; the piston runs away from what the rig sees
    faults: {stuck_encoder_after_s: 0.5}
    criteria:
      trip: following error

  - name: stuck_valve
    description: every spool freezes where it is at 0.5 s; the piston no longer follows the command
    faults: {stuck_valve_after_s: 0.5}
    criteria:
      trip: following error

  - name: heartbeat_silence
    description: the devices stop heartbeating at 0.5 s (their PDOs go on)
    faults: {heartbeat_silence_after_s: 0.5}
    # In lockstep the watchdogs count loop periods: the trip comes one heartbeat timeout of model time after
    # the last heartbeat, on a fast machine as on a slow one. Room for .ci/run's 1 s heartbeats in UML.
    duration_s: 4.0
    criteria:
      trip: heartbeat

  - name: reversed_valve
    description: >-
      the valve is wired the other way round (A and B swapped): every correction pushes the wrong way and
      the piston runs away towards the -0.5 m end at ~1.5 m/s, which the braking margin stops first
    faults: {reversed_valve: true}
    criteria:
      trip: soft limit

  - name: noisy_pressure
    description: 2 bar of extra Gaussian noise on every pressure reading
    faults: {noisy_pressure_pa: 2.0e+5, seed: 5}
    criteria:
      trip: pressure

  # -- Frame loss and latency (issue 21). Real time: lockstep waits for every answer (a lost frame there is a
  # "peer silent" trip after 10 s of wall time), so these run on the wall clock, one after the other (a
  # real-time case competes for the CPUs). Onsets are model time from the arming: 1 s in, the rig has armed
  # and tracks the cosine, so each case shows what the rig does when frames go missing while it moves.
  # The ride-through cases allow 0.2 s of stale sensors (safety.stale_cycles 200, its ordinary bound): what
  # they test is the fault, and a stalled CPU (a VM stalls its vCPUs for 1-25 ms, the UML guest up to ~0.2 s)
  # must not decide their verdict. The trip cases keep the config's stale_cycles: a stall only trips them sooner.
  # The ride-through cases track a 0.45 m cosine: the config's 0.5 m one ends on the soft limit itself, and a
  # cycle without a reading there has only the estimate, which coasts on past a piston stopped by its end stop.
  - name: frames_dropped
    description: every sensor frame is lost from the start; the rig must never command the valve blind
    faults: {drop_rate: 1.0}
    realtime: true
    criteria:
      trip: sensors not fresh

  - name: frames_dropped_while_moving
    description: >-
      from 1 s on, one sensor frame in ten is lost (seeded draws); the rig rides through: a lost frame is a
      held measurement, and a trip would need stale_cycles lost in a row
    faults: {drop_rate: 0.1, drop_after_s: 1.0, seed: 3}
    set: {safety.stale_cycles: 200, trajectory.amplitude_m: 0.45}
    realtime: true
    criteria:
      trip: none
      frames_lost: {min: 20}    # ~0.2 per cycle over the last second of the cosine (~210; ~50 at .ci/run's 4 ms)
      max_abs_error_m: {max: 0.01}   # tracks as without the fault (1.7 mm here), 6x room for a loaded machine

  - name: frames_lost_while_moving
    description: >-
      from 1 s on every sensor frame is lost; the rig trips on staleness within stale_cycles, mid-run (or the
      valve first, on its own RPDO deadline, EMCY 0x8250, when a stalled CPU delays the rig's setpoint past it:
      both are the protection working, which comes first depends on the machine, not on the code)
    faults: {drop_rate: 1.0, drop_after_s: 1.0}
    realtime: true
    criteria:
      trip: [sensor stale, error code 0x8250]   # the rig says "EMCY from valve_a (node 0x30): error code 0x8250"

  - name: latency_while_moving
    description: >-
      from 1 s on every sensor frame leaves 1 ms after its SYNC: past the 0.7 ms sensor wait, so each
      cycle's own answer is counted lost, but a later cycle takes it (up to 3 SYNCs old; its counter says
      when it was sampled, and the estimation puts it at that time): the rig rides through on measurements
      a cycle late. A rig or emulator a fraction of a millisecond late makes it two cycles, never stale.
    faults: {latency_s: 0.001, latency_after_s: 1.0}
    set: {safety.stale_cycles: 200, trajectory.amplitude_m: 0.45}
    realtime: true
    criteria:
      trip: none
      frames_lost: {min: 100}   # ~2 per cycle from 1 s on (~2100)
      max_abs_error_m: {max: 0.01}   # tracks as without the fault (1.3-1.9 mm here), 5x room for a loaded machine

  - name: latency_stale_while_moving
    description: >-
      from 1 s on every sensor frame leaves 20 ms after its SYNC, twenty cycles late: no answer is new enough
      to take (3 SYNCs at most),
      and the rig trips on staleness after stale_cycles, mid-run (or the valve first on its RPDO
      deadline, EMCY 0x8250: as in frames_lost_while_moving, either is right and the order follows the machine)
    faults: {latency_s: 0.02, latency_after_s: 1.0}
    realtime: true
    criteria:
      trip: [sensor stale, error code 0x8250]   # the rig says "EMCY from valve_a (node 0x30): error code 0x8250"

  # -- bus faults (issue #21): a device gone bus-off, a babbling node ---------------------------------------
  - name: bus_off
    description: >-
      the encoder goes bus-off at 0.5 s: no TPDO, heartbeat, EMCY or SDO answer, and it hears nothing (it is
      back after 30 s of wall time with its boot-up message, pre-operational: long after this case). Lockstep
      waits for every answer: the rig trips naming the encoder as the silent peer, after the lockstep wait
      (tests/system/test_bus_faults_system.py: in real time, on its staleness; the next run after it is back)
    faults: {bus_off_after_s: 0.5, bus_off_for_s: 30.0, bus_off_device: encoder}
    criteria:
      trip: no answer from encoder

  - name: babbling_node
    description: >-
      a node floods id 0x010 at 1 kHz from the arming on (+13 % bus load, above every frame of ours on a real
      bus); the rig counts it (frames bad), the bus load stays under safety.max_bus_load, and it rides it out
    faults: {babbling_id: 0x010, babbling_rate_hz: 1000}
    criteria:
      trip: none
      peak_bus_load: {min: 0.5, max: 0.8}
      frames_bad: {min: 1000}

  - name: babbling_flood
    description: >-
      a node floods id 0x002 at 6 kHz (+81 %: the bus is past saturation); the rig trips naming the bus load
      within its first 0.1 s window, the valve safe, never a hang
    faults: {babbling_id: 0x002, babbling_rate_hz: 6000}
    criteria:
      trip: bus load
