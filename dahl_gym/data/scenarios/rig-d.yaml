# `rig-d`: the second fine-tuning rig (docs/results/finetuning.md; earlier rounds in git history),
# every value its own
# (not lab's, rig-a's, rig-b's or rig-c's) and inside the `randomized` ranges. The policies
# trained in simulation never see it. What makes it hard for a policy trained on per-episode
# draws: friction that depends strongly on the joint angle (a 3- and 2-per-revolution
# pattern of 22 / 18 %) and a low-order cogging ripple, effects a per-episode draw averages
# out but one rig repeats every time. Load by name: `--scenario rig-d`.
name: rig-d
description: >-
  A sticky, position-dependent direct-drive rig: strong Stribeck peak (fs/fc 1.7 / 1.4 at
  vs 0.08 / 0.12 rad/s), shoulder and elbow friction varying 22 / 18 % with the angle at 3
  and 2 periods per revolution, a 12 / 24-per-revolution cogging ripple of 0.3 / 0.07 Nm,
  Coulomb levels 30 / 20 % above the model, a 180 g tip payload, 524288-count encoders, a
  1.5 ms velocity filter, a 13-bit DAC and a one-sample delay.

friction:
  static_ratio: [1.7, 1.4]          # fs/fc
  stribeck_velocity: [0.08, 0.12]   # rad/s
  bristle_damping: [9.0, 2.2]       # Nm s/rad, sigma1
  coulomb_asymmetry: [0.12, -0.15]  # relative: fc+ = fc (1 + a), fc- = fc (1 - a)
  position_amplitude: [0.22, 0.18]  # relative
  position_periods: [3, 2]          # 1/rev
  position_phase: [1.1, 3.7]        # rad
  drift_coulomb: [-0.1, -0.08]      # relative, final change of fc
  drift_viscous: [-0.12, 0.03]      # relative, final change of fv
  drift_time_constant: 90.0         # s

ripple:
  amplitude: [0.3, 0.07]            # Nm
  periods: [12, 24]                 # 1/rev

mismatch:                           # relative errors of the truth plant vs the model
  inertia_11: 0.12
  inertia_22: 0.09
  coupling: 0.12
  gravity_moment_1: 0.06
  gravity_moment_2: -0.12
  sigma0: [0.4, -0.25]
  coulomb: [0.3, 0.2]
  viscous: [0.25, -0.1]
  payload: 0.18                     # kg at the tip of link 2

sensing:
  encoder_counts: [524288, 524288]  # counts/rev
  velocity: difference              # backward difference of the encoder position
  velocity_filter_time_constant: 0.0015  # s
  velocity_noise: 0.002             # rad/s

actuation:
  torque_limit: [15.5, 4.3]         # Nm
  dac_bits: 13
  delay: 1                          # samples
