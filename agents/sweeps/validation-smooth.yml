# The validation sweep that chose the action-rate penalty (README "How results are chosen",
# the torque-smoothness target): the residual steps once per 10 ms action and those steps
# doubled joint 1's sample-to-sample torque change on `lab` (dtau1 2.0-2.8x pd-dahl's).
# `action_rate_penalty` c charges c ||a_k - a_(k-1)||^2 per step (rad/s)^2.
# Every job trains on per-episode `randomized` draws (held-out family references) and is
# scored, for the choice, ONLY on the validation set (8 `randomized` rigs, seeds 1000003+i,
# held-out family trajectories): summary.json "best_validation_l2t" and
# "best_validation_dtau_ratio" (joint 1's dtau RMS against the baseline's on the same rows).
# `lab` is scored during training (report_scenarios) for the curves only, never for the choice.
#
# The rule, fixed before the runs: per algorithm, among the penalties whose best model has a
# validation dtau1 ratio <= 1.5 the one with the lowest validation L2_T; if none is <= 1.5,
# the one with the lowest dtau1 ratio. One seed, 3 minutes each (as agents/sweeps/validation.yml).
#
#   dahl-gym sweep agents/sweeps/validation-smooth.yml
out: runs/validation-smooth
seeds: [0]
baselines: [pd-dahl]
algos: [tqc, sac]
scenarios: [randomized]
eval_scenario: randomized
report_scenarios: [lab]
reference: family-heldout
budget_min: 3
steps: 1000000
hp: {}
variants:
  rate0: {action_rate_penalty: 0.0}
  rate0.01: {action_rate_penalty: 0.01}
  rate0.03: {action_rate_penalty: 0.03}
  rate0.1: {action_rate_penalty: 0.1}
workers: 2
# Result (2026-12-17, best model's validation L2_T and joint 1's / joint 2's dtau ratio to the baseline;
# baseline 0.08581, +dob 0.03886 on the same 8 rigs; TQC 17 000-19 000 steps, SAC 31 000-35 000):
#   tqc  0: 0.02968, 2.76x / 1.17x   0.01: 0.03082, 1.29x / 1.06x   0.03: 0.03590, 1.16x / 1.05x   0.1: 0.06465, 1.08x / 1.01x
#   sac  0: 0.03132, 2.11x / 1.13x   0.01: 0.03298, 1.35x / 1.05x   0.03: 0.03491, 1.18x / 1.03x   0.1: 0.05303, 1.13x / 1.01x
# -> 0.01 for both (agents/hyperparams/*.yml; CrossQ, TD3 and PPO take the same value).
