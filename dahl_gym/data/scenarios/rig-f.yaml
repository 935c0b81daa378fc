# `rig-f`: the fourth fine-tuning rig (docs/results/finetuning.md; earlier rounds in git history,
# the retest of
# 2026-12-24), every value its own (not lab's or rig-a..e's) and inside the `randomized`
# ranges, written before any policy was scored on it. What the model misses here: a
# warm-up in which friction falls (Coulomb 20 / 12 %, viscous 22 / 10 % below where it
# starts, over 25 s), a slippery shoulder (Coulomb 22 % below the model) with heavily damped
# bristles and a strong 36-per-revolution cogging ripple, an elbow stickier than the model
# with soft bristles, a light shoulder inertia, no delay and coarse elbow encoders. The
# policies trained in simulation never see it. Load by name:
# `--scenario rig-f`.
name: rig-f
description: >-
  A warming-up rig with a slippery, cogging shoulder: friction falling 12-22 % over the
  first 25 s of each run, shoulder Coulomb friction 22 % below the model and elbow 15 %
  above, bristles 35 % stiffer / 25 % softer than the model, a 0.32 Nm 36-per-revolution
  shoulder ripple, friction varying 14 / 5 % with the angle, a 130 g payload, shoulder
  inertia 12 % below the model, 262144 / 65536-count encoders, a 1.5 ms velocity filter, a
  14-bit DAC and no delay.

friction:
  static_ratio: [1.3, 1.15]         # fs/fc
  stribeck_velocity: [0.05, 0.03]   # rad/s
  bristle_damping: [12.0, 0.3]      # Nm s/rad, sigma1
  coulomb_asymmetry: [-0.08, 0.1]   # relative: fc+ = fc (1 + a), fc- = fc (1 - a)
  position_amplitude: [0.14, 0.05]  # relative
  position_periods: [2, 1]          # 1/rev
  position_phase: [1.1, 4.2]        # rad
  drift_coulomb: [-0.2, -0.12]      # relative, final change of fc
  drift_viscous: [-0.22, -0.1]      # relative, final change of fv
  drift_time_constant: 25.0         # s

ripple:
  amplitude: [0.32, 0.04]           # Nm
  periods: [36, 16]                 # 1/rev

mismatch:                           # relative errors of the truth plant vs the model
  inertia_11: -0.12
  inertia_22: 0.08
  coupling: -0.14
  gravity_moment_1: 0.07
  gravity_moment_2: -0.11
  sigma0: [0.35, -0.25]
  coulomb: [-0.22, 0.15]
  viscous: [-0.2, 0.12]
  payload: 0.13                     # kg at the tip of link 2

sensing:
  encoder_counts: [262144, 65536]   # counts/rev
  velocity: difference              # backward difference of the encoder position
  velocity_filter_time_constant: 0.0015  # s
  position_noise: 1.5e-5            # rad
  velocity_noise: 0.007             # rad/s

actuation:
  torque_limit: [15.2, 3.9]         # Nm
  dac_bits: 14
  delay: 0                          # samples
