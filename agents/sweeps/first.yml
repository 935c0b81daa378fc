# The first configuration of the README's results (README, "Residual policies"): as
# readme.yml but with the residual bound, learning rate and selection trajectories of
# before (0.1 of the torque limit, 3e-4, 4 trajectories); readme.yml's values were chosen
# after these runs.
#
#   dahl-gym sweep agents/sweeps/first.yml
out: runs/first
seeds: [0, 1, 2, 3, 4]
baselines: [pd-dahl]
algos: [sac]
scenarios: ["lab:2,randomized:2"]
eval_scenario: lab
reference: family-heldout
steps: 1000000
budget_min: 15
hp:
  residual_scale: 0.1
  learning_rate: 3.0e-4
  eval_episodes: 4
workers: 2
evaluate:
  scenarios: [lab, paper, randomized, lab-matched]
  seeds: 5
  baselines: [id-static, id-dahl, pd-static, pd-dahl, pd-dahl+dob]
