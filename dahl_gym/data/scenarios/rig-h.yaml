# `rig-h`: a target rig of `dahl-gym tune` (issue 36, docs/results/tune.md), every value its
# own (not lab's or rig-a..g's) and inside the `randomized` ranges, written before any
# controller was scored on it. What the model misses here: a sticky, stiff new rig (static
# friction 55 % above Coulomb on the shoulder, Coulomb friction 20 / 28 % above the model),
# strongly damped shoulder bristles, a shoulder 10 % heavier and an elbow 9 % lighter than
# the model, a 28-per-revolution shoulder cogging ripple, friction varying 17 % with the
# shoulder angle, and fine 1048576 / 262144-count encoders without delay. Load by path:
# `--scenario dahl_gym/data/scenarios/rig-h.yaml`.
name: rig-h
description: >-
  A sticky, stiff new rig: static friction 55 / 35 % above Coulomb, Coulomb friction 20 / 28 %
  above the model and viscous 25 / 5 % below, shoulder bristles damped 7.5 Nm s/rad, a
  0.18 Nm 28-per-revolution shoulder ripple, friction varying 17 / 2 % with the angle, a 70 g
  payload, shoulder inertia 10 % above and elbow 9 % below the model, 1048576 / 262144-count
  encoders, a 0.8 ms velocity filter, a 15-bit DAC and no delay.

friction:
  static_ratio: [1.55, 1.35]        # fs/fc
  stribeck_velocity: [0.07, 0.1]    # rad/s
  bristle_damping: [7.5, 1.1]       # Nm s/rad, sigma1
  coulomb_asymmetry: [-0.14, 0.07]  # relative: fc+ = fc (1 + a), fc- = fc (1 - a)
  position_amplitude: [0.17, 0.02]  # relative
  position_periods: [3, 1]          # 1/rev
  position_phase: [2.7, 5.9]        # rad
  drift_coulomb: [-0.06, 0.01]      # relative, final change of fc
  drift_viscous: [0.03, -0.08]      # relative, final change of fv
  drift_time_constant: 50.0         # s

ripple:
  amplitude: [0.18, 0.015]          # Nm
  periods: [28, 44]                 # 1/rev

mismatch:                           # relative errors of the truth plant vs the model
  inertia_11: 0.1
  inertia_22: -0.09
  coupling: -0.06
  gravity_moment_1: -0.02
  gravity_moment_2: 0.1
  sigma0: [-0.15, 0.4]
  coulomb: [0.2, 0.28]
  viscous: [-0.25, -0.05]
  payload: 0.07                     # kg at the tip of link 2

sensing:
  encoder_counts: [1048576, 262144] # counts/rev
  velocity: difference              # backward difference of the encoder position
  velocity_filter_time_constant: 0.0008  # s
  position_noise: 1.0e-5            # rad
  velocity_noise: 0.006             # rad/s

actuation:
  torque_limit: [13.8, 3.7]         # Nm
  dac_bits: 15
  delay: 0                          # samples
