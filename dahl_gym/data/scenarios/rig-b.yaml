# `rig-b`: a third fixed rig, lighter and smoother than `lab`, every value its own and
# inside the `randomized` ranges (a test checks both). With `rig-a`: the rigs of the
# emulator's convergence study beside `lab` (docs/physics.md) and of the identification
# acceptance. Load by name: get_scenario("rig-b"), or `--scenario rig-b` on the command line.
name: rig-b
description: >-
  A lighter, smoother direct-drive rig than lab: a weak Stribeck peak at a low Stribeck
  velocity (fs/fc 1.15 / 1.25 at vs 0.015 / 0.02 rad/s), strongly position-dependent
  shoulder friction and cogging, bristles 35-40 % softer and Coulomb levels 10-20 % lower
  than the model, no payload, 131072-count encoders with position and velocity noise, a
  12-bit DAC and a one-sample delay.

friction:
  static_ratio: [1.15, 1.25]        # fs/fc
  stribeck_velocity: [0.015, 0.02]  # rad/s
  bristle_damping: [0.5, 0.2]       # Nm s/rad, sigma1
  coulomb_asymmetry: [-0.05, 0.06]  # relative: fc+ = fc (1 + a), fc- = fc (1 - a)
  position_amplitude: [0.2, 0.05]   # relative
  position_periods: [3, 4]          # 1/rev
  position_phase: [5.0, 0.3]        # rad
  drift_coulomb: [0.02, -0.05]      # relative, final change of fc
  drift_viscous: [0.0, -0.05]       # relative, final change of fv
  drift_time_constant: 10.0         # s

ripple:
  amplitude: [0.35, 0.02]           # Nm
  periods: [48, 48]                 # 1/rev

mismatch:                           # relative errors of the truth plant vs the model
  inertia_11: -0.1
  inertia_22: 0.1
  coupling: 0.15
  gravity_moment_1: 0.08
  gravity_moment_2: -0.1
  sigma0: [-0.4, -0.35]
  coulomb: [-0.2, -0.1]
  viscous: [0.1, 0.25]
  payload: 0.0                      # kg at the tip of link 2

sensing:
  encoder_counts: [131072, 131072]  # counts/rev
  velocity: difference              # backward difference of the encoder position
  position_noise: 1.0e-5            # rad
  velocity_noise: 0.005             # rad/s

actuation:
  torque_limit: [14.0, 3.8]         # Nm
  dac_bits: 12
  delay: 1                          # samples
