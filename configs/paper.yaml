# The rig of Wang, Kotta & Ke (2007), read with ../shared/paper/READING.md:
# rodless 32 mm bore, 1 m stroke, one 5-port valve; controller (16) with a
# triple pole at -15 rad/s; the paper's cosine from -0.5 m to +0.5 m in 2 s.
plant:
  mass_kg: 10.0
  bore_m: 0.032
  rod_m: 0.0
  stroke_m: 1.0
  dead_length_m: 0.10
  supply_pa: 6.0e+5
  exhaust_pa: 1.0e+5
  temperature_k: 293.0
  discharge_coefficient: 0.8
  heat_ratio: 1.4
  gas_constant_jpkgk: 287.0
  friction:
    static_n: 0.0
    coulomb_n: 0.0
    viscous_nspm: 15.0
  valve:
    layout: five_port
    max_spool_m: 1.0e-3
    port_width_m: 8.0e-3
  initial:
    position_m: -0.5
    velocity_mps: 0.0
    pressure_a_pa: 4.5e+5
    pressure_b_pa: 4.2e+5

controller:
  name: eq16
  friction_compensation: false   # false | paper (Section 6; true) | observer (controller.observer.*)
  poles: [-15, -15, -15]
  kappa: 100
  x1max_m: 0.5
  eq24:                          # each law's own parameters: controller.<law>.* (eq17/eq20: q, pb_set_pa; pid)
    mu: 0.75
    eta: 0.70

trajectory:
  kind: cosine
  amplitude_m: 0.5
  period_s: 4.0
  duration_s: 2.0

loop:
  period_s: 0.001

safety:
  soft_limits_m: [-0.5, 0.5]
  following_error_m: 0.05

simulate:
  sensors: ideal

logging:
  enabled: true
  directory: runs
