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
