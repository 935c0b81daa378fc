# The `randomized` scenario: `lab` with every effect drawn per episode (for robust
# policies). Each range contains the lab value (a test checks it); the parameters not
# listed keep lab's values. Read with the same loader as users' scenario files.
name: randomized
base: lab
description: >-
  Per-episode draws of every effect from ranges that contain the lab rig (for robust
  policies).

randomize:
  friction:
    static_ratio: [1.0, 1.8]
    stribeck_velocity: [0.01, 0.2]
    bristle_damping: [[0.0, 15.0], [0.0, 3.0]]   # [[low1, high1], [low2, high2]]
    coulomb_asymmetry: [-0.2, 0.2]
    position_amplitude: [0.0, 0.25]
    position_periods: [1, 4]
    position_phase: [0.0, 6.283185307179586]     # [0, 2 pi]
    drift_coulomb: [-0.25, 0.05]
    drift_viscous: [-0.3, 0.05]
    drift_time_constant: [5.0, 120.0]
  ripple:
    amplitude: [[0.0, 0.4], [0.0, 0.1]]
    periods: [8, 64]
  mismatch:
    inertia_11: [-0.15, 0.15]
    inertia_22: [-0.15, 0.15]
    coupling: [-0.2, 0.2]
    gravity_moment_1: [-0.1, 0.1]
    gravity_moment_2: [-0.15, 0.15]
    sigma0: [-0.5, 0.5]
    coulomb: [-0.3, 0.4]
    viscous: [-0.3, 0.3]
    payload: [0.0, 0.2]                          # heavier saturates the 4 Nm elbow on this trajectory
  sensing:
    encoder_counts: [65536, 1048576]
    velocity_filter_time_constant: [0.0, 0.002]
    position_noise: [0.0, 2.0e-5]
    velocity_noise: [0.0, 0.01]
  actuation:
    torque_limit: [[13.5, 16.5], [3.6, 4.4]]
    dac_bits: [12, 16]
    delay: [0, 1]
