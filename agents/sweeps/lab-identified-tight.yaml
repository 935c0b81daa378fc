# Training (and validation) rigs around the IDENTIFIED model of lab, as tight as a lab can
# justify without its arm's truth (docs/results/learning.md, "Tight ranges"):
# - mismatch: +- the largest error identification made on six frozen draws whose truth is
#   known and that no test set holds ('python -m benchmarks.identification errors', rigs
#   randomized@11..16, rounded up to 0.05); no payload draw (the identified rigid body
#   already holds what the arm carries);
# - sensing and actuation: lab's own hardware, which its lab knows from the datasheet and
#   its own software (encoder counts, velocity filter, torque limits, DAC bits, the
#   one-sample delay); the noise levels drawn as in randomized;
# - everything identification does not pin down (Stribeck, position-dependent and drifting
#   friction, cogging ripple, the Coulomb asymmetry on top of the identified fc+/fc-): the
#   randomized ranges, as in lab-identified.yaml.
# The rule was fixed before any run on these files.
name: lab-identified-tight
base: randomized
base_model: lab-identified-model.yaml
description: >-
  Per-episode draws around the identified model of lab (lab-identified-model.yaml): mismatch as wide as
  identification's measured error, lab's own sensing and actuation.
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
    encoder_counts: [[655360, 655360], [655360, 655360]]
    velocity_filter_time_constant: [0.0, 0.0]
  actuation:
    torque_limit: [[15.0, 15.0], [4.0, 4.0]]
    dac_bits: [16, 16]
    delay: [1, 1]
