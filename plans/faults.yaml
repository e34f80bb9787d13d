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

  # Frame loss and latency are wall-time faults: in lockstep the rig waits up to 1 s a cycle for its
  # answers (and the valve's heartbeat watchdog then fires), so these cases run in real time; real-time
  # cases never run in parallel with others (they would compete for the CPUs).
  - name: frames_dropped
    description: every sensor frame is lost from the start; the rig must never command the valve blind
    faults: {drop_rate: 1.0}
    realtime: true
    criteria:
      trip: sensors not fresh

  - name: latency
    description: >-
      every sensor frame leaves 20 ms after its SYNC; no frame is fresh, the rig refuses to arm (or, when a
      loaded machine slowed the loop so much that a late frame passed for fresh, trips on staleness)
    faults: {latency_s: 0.02}
    realtime: true
    criteria:
      trip: [sensors not fresh, sensor stale]

  - name: noisy_pressure
    description: 2 bar of extra Gaussian noise on every pressure reading
    faults: {noisy_pressure_pa: 2.0e+5, seed: 5}
    criteria:
      trip: pressure
