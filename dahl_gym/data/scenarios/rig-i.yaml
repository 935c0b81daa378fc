# `rig-i`: a target rig of `dahl-gym tune` (issue 36, docs/results/tune.md), every value its
# own (not lab's or rig-a..h's) and inside the `randomized` ranges, written before any
# controller was scored on it. What the model misses here: a fast warm-up (Coulomb friction
# 15 / 20 % and viscous 6 / 25 % lower after 15 s), a slippery rig (Coulomb 12 / 18 % below
# the model) whose elbow sticks hard (static friction 70 % above Coulomb, a wide 0.15 rad/s
# Stribeck region), friction varying 20 % with the elbow angle, a 52-per-revolution shoulder
# ripple, a 110 g payload, a coarse 12-bit DAC and a one-sample delay. Load by path:
# `--scenario dahl_gym/data/scenarios/rig-i.yaml`.
name: rig-i
description: >-
  A fast-warming, slippery rig with a sticky elbow: friction falling 6-25 % over the first
  15 s of each run, Coulomb friction 12 / 18 % below the model and viscous 15 / 8 % above,
  elbow static friction 70 % above Coulomb with a 0.15 rad/s Stribeck region, a 0.1 Nm
  52-per-revolution shoulder ripple, friction varying 3 / 20 % with the angle, a 110 g
  payload, elbow inertia 5 % above the model, 131072-count encoders, a 1 ms velocity filter,
  a 12-bit DAC and a one-sample delay.

friction:
  static_ratio: [1.2, 1.7]          # fs/fc
  stribeck_velocity: [0.02, 0.15]   # rad/s
  bristle_damping: [1.2, 2.5]       # Nm s/rad, sigma1
  coulomb_asymmetry: [0.03, -0.05]  # relative: fc+ = fc (1 + a), fc- = fc (1 - a)
  position_amplitude: [0.03, 0.2]   # relative
  position_periods: [4, 2]          # 1/rev
  position_phase: [3.4, 2.6]        # rad
  drift_coulomb: [-0.15, -0.2]      # relative, final change of fc
  drift_viscous: [-0.06, -0.25]     # relative, final change of fv
  drift_time_constant: 15.0         # s

ripple:
  amplitude: [0.1, 0.05]            # Nm
  periods: [52, 20]                 # 1/rev

mismatch:                           # relative errors of the truth plant vs the model
  inertia_11: -0.03
  inertia_22: 0.05
  coupling: 0.02
  gravity_moment_1: 0.09
  gravity_moment_2: -0.06
  sigma0: [0.25, -0.1]
  coulomb: [-0.12, -0.18]
  viscous: [0.15, 0.08]
  payload: 0.11                     # kg at the tip of link 2

sensing:
  encoder_counts: [131072, 131072]  # counts/rev
  velocity: difference              # backward difference of the encoder position
  velocity_filter_time_constant: 0.001  # s
  position_noise: 8.0e-6            # rad
  velocity_noise: 0.002             # rad/s

actuation:
  torque_limit: [16.0, 4.3]         # Nm
  dac_bits: 12
  delay: 1                          # samples
