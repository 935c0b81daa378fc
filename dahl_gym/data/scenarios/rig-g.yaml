# `rig-g`: the fifth fine-tuning rig (docs/results/finetuning.md; earlier rounds in git history,
# the clean test of
# 2026-12-24, third round), every value its own (not lab's or rig-a..f's) and inside the
# `randomized` ranges, written before any policy was scored on it (rig-f's scores had been
# seen over several rounds, so it could no longer be a clean test). What the model misses
# here: a worn rig whose friction depends on the direction (Coulomb 15 % higher one way on
# the shoulder, 12 % lower on the elbow), friction rising 4 % as it runs (a drying seal),
# a heavy 160 g payload with an elbow inertia 13 % above the model, a wide Stribeck region,
# a 22-per-revolution elbow ripple, fine 524288-count encoders behind a 2 ms velocity
# filter and a one-sample delay. The policies trained in simulation never see it. Load by
# name: `--scenario rig-g`.
name: rig-g
description: >-
  A worn, direction-dependent rig with a heavy load: Coulomb friction 15 % higher in one
  direction on the shoulder and 12 % lower on the elbow, rising 4 / 3 % over the first
  70 s of each run, shoulder Coulomb friction 12 % and elbow viscous 18 % above the model,
  a wide Stribeck region (0.12 / 0.08 rad/s), a 0.07 Nm 22-per-revolution elbow ripple,
  friction varying 6 / 11 % with the angle, a 160 g payload, elbow inertia 13 % above the
  model, 524288-count encoders, a 2 ms velocity filter, a 13-bit DAC and a one-sample delay.

friction:
  static_ratio: [1.45, 1.25]        # fs/fc
  stribeck_velocity: [0.12, 0.08]   # rad/s
  bristle_damping: [4.5, 1.9]       # Nm s/rad, sigma1
  coulomb_asymmetry: [0.15, -0.12]  # relative: fc+ = fc (1 + a), fc- = fc (1 - a)
  position_amplitude: [0.06, 0.11]  # relative
  position_periods: [1, 3]          # 1/rev
  position_phase: [5.3, 0.4]        # rad
  drift_coulomb: [0.04, 0.03]       # relative, final change of fc
  drift_viscous: [0.02, 0.04]       # relative, final change of fv
  drift_time_constant: 70.0         # s

ripple:
  amplitude: [0.05, 0.07]           # Nm
  periods: [22, 22]                 # 1/rev

mismatch:                           # relative errors of the truth plant vs the model
  inertia_11: 0.06
  inertia_22: 0.13
  coupling: 0.09
  gravity_moment_1: 0.03
  gravity_moment_2: 0.06
  sigma0: [0.15, 0.3]
  coulomb: [0.12, -0.07]
  viscous: [0.05, 0.18]
  payload: 0.16                     # kg at the tip of link 2

sensing:
  encoder_counts: [524288, 524288]  # counts/rev
  velocity: difference              # backward difference of the encoder position
  velocity_filter_time_constant: 0.002  # s
  position_noise: 5.0e-6            # rad
  velocity_noise: 0.004             # rad/s

actuation:
  torque_limit: [14.1, 4.2]         # Nm
  dac_bits: 13
  delay: 1                          # samples
