# `rig-e`: the third fine-tuning rig (docs/results/finetuning.md; earlier rounds in git history,
# the retest of
# 2026-12-23), every value its own (not lab's or rig-a..d's) and inside the `randomized`
# ranges, written before any policy was scored on it. What the model misses here: viscous
# friction about 30 % above the model on both joints (cold grease), an elbow 35 % stickier
# with a sharp Stribeck peak, stiff elbow bristles and soft shoulder ones, a weak elbow
# (3.65 Nm), a coarse 12-bit DAC and a one-sample delay. The policies trained in simulation
# never see it. Load by name: `--scenario rig-e`.
name: rig-e
description: >-
  A viscous rig with a sticky, weak elbow: viscous friction 30 / 28 % and elbow Coulomb
  friction 35 % above the model (shoulder 10 % below), a sharp elbow Stribeck peak (fs/fc
  1.6 at 0.015 rad/s), bristles 45 % softer / stiffer than the model, friction varying
  8 / 10 % with the angle, a 10-per-revolution elbow ripple, a 90 g payload, a 3.65 Nm
  elbow limit, 131072-count encoders, a 0.8 ms velocity filter, a 12-bit DAC and a
  one-sample delay.

friction:
  static_ratio: [1.05, 1.6]         # fs/fc
  stribeck_velocity: [0.18, 0.015]  # rad/s
  bristle_damping: [0.5, 2.8]       # Nm s/rad, sigma1
  coulomb_asymmetry: [0.05, 0.18]   # relative: fc+ = fc (1 + a), fc- = fc (1 - a)
  position_amplitude: [0.08, 0.10]  # relative
  position_periods: [4, 3]          # 1/rev
  position_phase: [5.0, 2.0]        # rad
  drift_coulomb: [0.03, -0.05]      # relative, final change of fc
  drift_viscous: [0.04, -0.05]      # relative, final change of fv
  drift_time_constant: 40.0         # s

ripple:
  amplitude: [0.05, 0.09]           # Nm
  periods: [60, 10]                 # 1/rev

mismatch:                           # relative errors of the truth plant vs the model
  inertia_11: 0.04
  inertia_22: -0.06
  coupling: 0.18
  gravity_moment_1: -0.09
  gravity_moment_2: 0.13
  sigma0: [-0.45, 0.45]
  coulomb: [-0.1, 0.35]
  viscous: [0.3, 0.28]
  payload: 0.09                     # kg at the tip of link 2

sensing:
  encoder_counts: [131072, 131072]  # counts/rev
  velocity: difference              # backward difference of the encoder position
  velocity_filter_time_constant: 0.0008  # s
  position_noise: 1.0e-5            # rad
  velocity_noise: 0.004             # rad/s

actuation:
  torque_limit: [13.8, 3.65]        # Nm
  dac_bits: 12
  delay: 1                          # samples
