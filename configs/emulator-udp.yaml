# The paper's rig (configs/paper.yaml) with its devices impersonated by the plant
# emulator over python-can's udp_multicast transport. ONLY inside a private
# network namespace (tests/system/netns.py): in the default namespace the
# multicast datagrams would leave the machine.
#   ip netns exec NS .venv/bin/rig emulate configs/emulator-udp.yaml
#   ip netns exec NS .venv/bin/rig run configs/emulator-udp.yaml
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
  # A CI transport on shared VMs: a vCPU is held 1-25 ms now and then, which silences the emulator
  # for as many cycles, and on a loaded VM several such stalls come close together (the loop and the
  # emulator both late); 50 ms of silence (not 10) before the staleness trip. A rig keeps 10.
  stale_cycles: 50

logging:
  enabled: true
  directory: runs

emulator:
  plant: {}                 # e.g. {mass_kg: 12.0} for a plant that differs from the controller's model
  sensors:
    encoder_resolution_m: 1.0e-6
    pressure_noise_pa: 200.0
    seed: 1
  faults: {}                # e.g. rig emulate ... --fault drop_rate=0.01
  heartbeat_timeout_s: 0.3  # the valve's consumer time for the rig's heartbeat
  start_operational: false  # CANopen boot: pre-operational until the rig's NMT start

can:
  interface: udp_multicast
  channel: 239.74.163.2     # IPv4 group; needs lo up with a 224.0.0.0/4 route (private netns)
  bitrate: null             # udp_multicast has no bit rate
  heartbeat_period_s: 0.1
