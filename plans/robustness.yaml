# Robustness of the default controller ((16), triple pole at -15 rad/s, no friction compensation)
# to a plant that differs from its model: the controller keeps configs/paper.yaml's plant (10 kg,
# no friction, ideal valve), the plant the simulation or emulator integrates varies (emulator.plant.*).
# 5 masses x 4 static frictions x 3 valve dead bands = 60 cases. Cases fail where the controller
# stops tracking: the verdicts map the envelope (at 20-25 kg it overshoots the +0.5 m end: soft limit).
#   rig test plans/robustness.yaml --workers 2
#   rig sweep plans/robustness.yaml --figure max_abs_error_m --x emulator.plant.mass_kg --y emulator.plant.friction.static_n
name: robustness
description: default controller against mass, static friction and valve dead band it does not know
config: ../configs/paper.yaml
criteria:
  trip: none
  max_abs_error_m: {max: 0.025}      # the paper's line between tracking and not (2.5 % of the stroke)
scenarios:
  - name: eq16
    matrix:
      emulator.plant.mass_kg: [5.0, 10.0, 15.0, 20.0, 25.0]        # the paper doubles the mass
      emulator.plant.friction.static_n: [0.0, 15.0, 30.0, 45.0]
      emulator.plant.valve.dead_band_m: [0.0, 2.0e-5, 5.0e-5]      # of the 1 mm spool travel
