# A variant of readme.yml after its first runs (see README, "Residual policies"): the
# residual bound doubled (joint 2 saturated 7 % of the time at 0.1), a lower learning rate
# (the default runs peaked after ~20k steps, then drifted) and twice as frequent
# evaluations (model selection on held-out family trajectories on lab).
#
#   dahl-gym sweep agents/sweeps/variant.yml
out: runs/variant
seeds: [0, 1, 2]
baselines: [pd-dahl]
algos: [sac]
scenarios: [randomized]
eval_scenario: lab
reference: family-heldout
steps: 1000000
budget_min: 15
hp:
  residual_scale: 0.2
  learning_rate: 1.0e-4
  eval_freq: 5000
workers: 2
evaluate:
  scenarios: [lab, paper, randomized, lab-matched]
  seeds: 3            # one sample per trained seed
  baselines: [pd-dahl]
