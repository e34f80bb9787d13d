# Every case of ../shared/paper/READING.md's results table ("What a faithful implementation
# should show"), with the paper's own bounds as criteria. The paper's rig: configs/paper.yaml
# (controller (16), triple pole at -15 rad/s, the cosine from -0.5 m to +0.5 m in 2 s).
#   rig test plans/paper.yaml                      # --target sim (default), in process
#   rig test plans/paper.yaml --target emulator    # rig emulate + rig run per case, lockstep
# Reference-simulation figures are in the comments, for orientation only (not criteria).
name: paper
description: Wang, Kotta & Ke (2007) results, the paper's bounds
config: ../configs/paper.yaml
criteria:
  trip: none                               # every case runs to the trajectory's end

scenarios:
  - name: eq16
    description: (16), no friction -- max error < 6 mm (reference 1.4 mm)
    criteria:
      max_abs_error_m: {max: 6.0e-3}

  - name: eq19
    description: (19), no friction -- < 6 mm (reference 5.0 mm)
    set: {controller.name: eq19}
    criteria:
      max_abs_error_m: {max: 6.0e-3}

  - name: eq24
    description: >-
      (24), K3 = 0 -- within +-9 mm, responses more violent (reference 5.1 mm, velocity error
      0.12 m/s vs 0.018). It reaches the +0.5 m end at ~0.2 m/s near t = 1.93 s, which the default
      braking margin refuses; the paper has no soft limits.
      With the encoder (emulator) the piston arrives on the end stop at ~0.26 m/s: the soft limit
      on the cylinder's end goes by the encoder's reading there, not the estimate, which coasts on
      past the stop for a few ms.
    set: {controller.name: eq24, safety.braking_mps2: 1000}
    criteria:
      max_abs_error_m: {max: 9.0e-3}
      max_abs_velocity_error_mps: {min_ratio: 3, of: eq16}

  - name: eq16_fc20_fs30
    description: (16), Fc = 20 N, Fs = 30 N -- error over 2.5 % of the 1 m stroke, stuck ~0.1 s at start (25.8 mm)
    set: {plant.friction.coulomb_n: 20, plant.friction.static_n: 30}
    criteria:
      max_abs_error_m: {min: 0.025}
      stuck_time_s: {min: 0.05}

  - name: eq16_fs45
    description: (16), Fs = 45 N, without compensation (reference 19.4 mm)
    set: {plant.friction.static_n: 45}

  - name: eq16_fs45_compensated
    description: >-
      (16), Fs = 45 N, with the compensation of Section 6 -- reduced dramatically (reference 3.8 mm).
      The paper measures the acceleration: simulation with ideal sensors only.
    set: {plant.friction.static_n: 45, controller.friction_compensation: true}
    targets: [sim]
    criteria:
      max_abs_error_m: {max_ratio: 0.5, of: eq16_fs45}
      stuck_time_s: {max_ratio: 1.0, of: eq16_fs45}

  - name: eq16_fs45_compensated_encoder
    description: >-
      The same law fed by the acceleration a rig has, estimated from a 1 um encoder (emulator, rig):
      the estimator's lag costs the paper's halving (11.1 vs 19.4 mm; issue 9 builds a compensation
      for real sensors), so here: a real reduction, and the stick-slip (stuck time) at least halved.
    set: {plant.friction.static_n: 45, controller.friction_compensation: true}
    targets: [emulator, bus]
    criteria:
      max_abs_error_m: {max_ratio: 0.75, of: eq16_fs45}
      stuck_time_s: {max_ratio: 0.5, of: eq16_fs45}

  - name: eq16_fc20_fs45
    description: (16), Fc = 20 N, Fs = 45 N, without compensation (reference 26.9 mm, RMS 24.8 mm)
    set: {plant.friction.coulomb_n: 20, plant.friction.static_n: 45}

  - name: eq16_fc20_fs45_compensated
    description: >-
      (16), Fc = 20 N, Fs = 45 N, with the compensation of Section 6 -- reduced dramatically
      (reference 13.2 mm, RMS 6.0 mm); measured acceleration: simulation with ideal sensors only.
    set: {plant.friction.coulomb_n: 20, plant.friction.static_n: 45, controller.friction_compensation: true}
    targets: [sim]
    criteria:
      max_abs_error_m: {max_ratio: 0.5, of: eq16_fc20_fs45}
      rms_error_m: {max_ratio: 0.5, of: eq16_fc20_fs45}
      stuck_time_s: {max_ratio: 1.0, of: eq16_fc20_fs45}

  - name: eq16_fc20_fs45_compensated_encoder
    description: >-
      The same with the encoder-estimated acceleration (emulator, rig; 14.6 vs 27.0 mm, RMS 6.2 vs
      24.8 mm in simulation with modelled sensors): a real reduction, RMS at least halved.
    set: {plant.friction.coulomb_n: 20, plant.friction.static_n: 45, controller.friction_compensation: true}
    targets: [emulator, bus]
    criteria:
      max_abs_error_m: {max_ratio: 0.75, of: eq16_fc20_fs45}
      rms_error_m: {max_ratio: 0.5, of: eq16_fc20_fs45}
      stuck_time_s: {max_ratio: 1.0, of: eq16_fc20_fs45}
