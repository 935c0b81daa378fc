# `rig-a`: a second fixed rig, heavier and stickier than `lab`, every value its own and
# inside the `randomized` ranges (a test checks both). With `rig-b` it is the pair of rigs
# the emulator's convergence study covers beside `lab` (docs/physics.md) and the rigs the
# identification acceptance is measured on, so that nothing is tuned to `lab` alone.
# Load by name: get_scenario("rig-a"), or `--scenario rig-a` on the command line.
name: rig-a
description: >-
  A heavier, stickier direct-drive rig than lab: a strong Stribeck peak at a high
  Stribeck velocity (fs/fc 1.6 / 1.5 at vs 0.1 / 0.06 rad/s), damped bristles, stiffer
  bristles and higher Coulomb levels than the model, a 150 g tip payload, friction that
  falls 15-20 % over a minute of warm-up, 262144-count encoders with a 1 ms velocity
  filter, a 14-bit DAC and no computation delay.

friction:
  static_ratio: [1.6, 1.5]          # fs/fc
  stribeck_velocity: [0.1, 0.06]    # rad/s
  bristle_damping: [6.0, 1.5]       # Nm s/rad, sigma1
  coulomb_asymmetry: [0.08, 0.1]    # relative: fc+ = fc (1 + a), fc- = fc (1 - a)
  position_amplitude: [0.05, 0.08]  # relative
  position_periods: [1, 2]          # 1/rev
  position_phase: [2.0, 4.0]        # rad
  drift_coulomb: [-0.2, -0.15]      # relative, final change of fc
  drift_viscous: [-0.25, -0.2]      # relative, final change of fv
  drift_time_constant: 60.0         # s

ripple:
  amplitude: [0.15, 0.06]           # Nm
  periods: [16, 16]                 # 1/rev

mismatch:                           # relative errors of the truth plant vs the model
  inertia_11: 0.08
  inertia_22: -0.05
  coupling: -0.1
  gravity_moment_1: -0.04
  gravity_moment_2: 0.08
  sigma0: [0.3, 0.2]
  coulomb: [0.25, 0.15]
  viscous: [-0.2, 0.25]
  payload: 0.15                     # kg at the tip of link 2

sensing:
  encoder_counts: [262144, 262144]  # counts/rev
  velocity: difference              # backward difference of the encoder position
  velocity_filter_time_constant: 0.001  # s

actuation:
  torque_limit: [16.0, 4.2]         # Nm
  dac_bits: 14
  delay: 0                          # samples
