# The `lab` scenario: one fixed rig that is not the controllers' model.
#
# Calibrated so that each of the four baselines' peak errors is within a factor of 2 of
# the paper's hardware peaks and the Dahl-based controllers still beat static compensation
# (docs/scenarios.md, "How lab was calibrated"). dahl_gym.scenarios reads this file with
# the same loader as users' scenario files (`get_scenario("my_rig.yaml")`), so it is also
# a complete example of the format; keys and units are in docs/scenarios.md.
name: lab
description: >-
  A direct-drive rig that is not the model: LuGre friction with a Stribeck peak,
  asymmetric and position-dependent Coulomb levels and a warm-up drift, motor cogging,
  few-percent rigid-body errors, a 50 g tip payload and misidentified friction,
  655360-count encoders with backward-difference velocity, 15/4 Nm amplifiers with a
  16-bit DAC and a one-sample delay.

friction:
  static_ratio: [1.3, 1.3]          # fs/fc
  stribeck_velocity: [0.03, 0.03]   # rad/s
  bristle_damping: [2.0, 0.5]       # Nm s/rad, sigma1
  coulomb_asymmetry: [0.12, -0.14]  # relative: fc+ = fc (1 + a), fc- = fc (1 - a)
  position_amplitude: [0.1, 0.15]   # relative
  position_periods: [2, 3]          # 1/rev
  position_phase: [0.5, 1.5]        # rad
  drift_coulomb: [-0.1, -0.1]       # relative, final change of fc
  drift_viscous: [-0.15, -0.15]     # relative, final change of fv
  drift_time_constant: 30.0         # s

ripple:
  amplitude: [0.24, 0.04]           # Nm
  periods: [32, 32]                 # 1/rev

mismatch:                           # relative errors of the truth plant vs the model
  inertia_11: -0.06
  inertia_22: 0.03
  coupling: 0.05
  gravity_moment_1: 0.05
  gravity_moment_2: -0.03
  sigma0: [-0.25, -0.25]
  coulomb: [-0.06, 0.3]
  viscous: [0.2, -0.15]
  payload: 0.05                     # kg at the tip of link 2

sensing:
  encoder_counts: [655360, 655360]  # counts/rev
  velocity: difference              # backward difference of the encoder position

actuation:
  torque_limit: [15.0, 4.0]         # Nm
  dac_bits: 16
  delay: 1                          # samples
