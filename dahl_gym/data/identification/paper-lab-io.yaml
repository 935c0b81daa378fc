# `paper-lab-io`: the paper's plant (the identification's model class contains the truth)
# seen through lab's sensing and actuation, plus a small encoder noise so that the seeds
# of the identification acceptance differ (docs/identification.md). Load by path:
# `dahl-gym identify --backend sim --scenario dahl_gym/data/identification/paper-lab-io.yaml`.
name: paper-lab-io
description: >-
  The paper's Dahl plant and rigid body, lab's 655360-count encoders with
  backward-difference velocity, 15/4 Nm amplifiers, 16-bit DAC and one-sample delay,
  and 2e-6 rad of encoder noise (a fifth of a count) so that seeds differ.

sensing:
  encoder_counts: [655360, 655360]  # counts/rev
  velocity: difference              # backward difference of the encoder position
  position_noise: [2.0e-6, 2.0e-6]  # rad, std before quantisation

actuation:
  torque_limit: [15.0, 4.0]         # Nm
  dac_bits: 16
  delay: 1                          # samples
