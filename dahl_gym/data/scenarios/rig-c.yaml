# `rig-c`: the fine-tuning acceptance rig (`dahl-gym finetune`, docs/results/finetuning.md;
# earlier rounds in git history), every value its own (not lab's, rig-a's, rig-b's or rig-d's) and
# inside the
# `randomized` ranges: lighter and less sticky than the model, a strong shoulder cogging at
# a high count, and friction that drifts only 2-4 % (so an arm warm from fine-tuning and a
# cold evaluation episode meet the same rig). The policies trained in simulation never see
# it; on it they are worse than the classical pd-dahl+dob, the case fine-tuning is for.
# Load by name: `--scenario rig-c`.
name: rig-c
description: >-
  A light rig with low friction that barely drifts: a mild Stribeck peak (fs/fc 1.3 / 1.1 at
  vs 0.03 / 0.05 rad/s), softer bristles and Coulomb levels 20 / 25 % below the model,
  shoulder friction varying 12 % once per revolution, a 40-per-revolution shoulder ripple
  of 0.25 Nm, friction drifting 2-4 % over two minutes, inertia 8-12 % below the model,
  a 20 g tip sensor, 65536-count encoders with noise, a 16-bit DAC and no delay.

friction:
  static_ratio: [1.3, 1.1]          # fs/fc
  stribeck_velocity: [0.03, 0.05]   # rad/s
  bristle_damping: [2.0, 0.8]       # Nm s/rad, sigma1
  coulomb_asymmetry: [-0.1, 0.04]   # relative
  position_amplitude: [0.12, 0.03]  # relative
  position_periods: [1, 4]          # 1/rev
  position_phase: [0.4, 5.5]        # rad
  drift_coulomb: [-0.04, -0.02]     # relative, final change of fc
  drift_viscous: [-0.03, 0.02]      # relative, final change of fv
  drift_time_constant: 110.0        # s

ripple:
  amplitude: [0.25, 0.03]           # Nm
  periods: [40, 56]                 # 1/rev

mismatch:                           # relative errors of the truth plant vs the model
  inertia_11: -0.08
  inertia_22: -0.12
  coupling: -0.15
  gravity_moment_1: -0.07
  gravity_moment_2: 0.05
  sigma0: [-0.3, -0.45]
  coulomb: [-0.2, -0.25]
  viscous: [-0.1, 0.15]
  payload: 0.02                     # kg at the tip of link 2 (a light sensor)

sensing:
  encoder_counts: [65536, 65536]    # counts/rev
  velocity: difference
  position_noise: 1.5e-5            # rad
  velocity_noise: 0.008             # rad/s

actuation:
  torque_limit: [14.5, 3.7]         # Nm
  dac_bits: 16
  delay: 0                          # samples
