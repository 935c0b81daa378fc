# Training (and validation) rigs around the IDENTIFIED model of rig-a, as tight as a lab can
# justify without its arm's truth (docs/results/learning.md, "Tight ranges"):
# - mismatch: +- the largest error identification made on six frozen draws whose truth is
#   known and that no test set holds ('python -m benchmarks.identification errors', rigs
#   randomized@11..16, rounded up to 0.05); no payload draw (the identified rigid body
#   already holds what the arm carries);
# - sensing and actuation: rig-a's own hardware, which its lab knows from the datasheet and
#   its own software (encoder counts, velocity filter, torque limits, DAC bits, the
#   one-sample delay); the noise levels drawn as in randomized;
# - everything identification does not pin down (Stribeck, position-dependent and drifting
#   friction, cogging ripple, the Coulomb asymmetry on top of the identified fc+/fc-): the
#   randomized ranges, as in rig-a-identified.yaml.
# The rule was fixed before any run on these files.
name: rig-a-identified-tight
base: randomized
base_model: rig-a-identified-model.yaml
description: >-
  Per-episode draws around the identified model of rig-a (rig-a-identified-model.yaml): mismatch as wide as
  identification's measured error, rig-a's own sensing and actuation.
randomize:
  mismatch:
    inertia_11: [-0.05, 0.05]
    inertia_22: [-0.10, 0.10]
    coupling: [-0.15, 0.15]
    gravity_moment_1: [-0.05, 0.05]
    gravity_moment_2: [-0.05, 0.05]
    sigma0: [[-0.10, 0.10], [-0.30, 0.30]]
    coulomb: [[-0.30, 0.30], [-0.25, 0.25]]
    viscous: [[-0.40, 0.40], [-0.20, 0.20]]
    payload: [0.0, 0.0]
  sensing:
    encoder_counts: [[262144, 262144], [262144, 262144]]
    velocity_filter_time_constant: [0.001, 0.001]
  actuation:
    torque_limit: [[16.0, 16.0], [4.2, 4.2]]
    dac_bits: [14, 14]
    delay: [0, 0]
