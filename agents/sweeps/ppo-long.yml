# PPO at a longer budget (docs/results/learning.md): PPO is not competitive in
# the 4 min of agents/sweeps/readme.yml (validation L2_T still falling at the end), so one
# seed with the same settings at 15 min wall clock shows where it gets. Same protocol:
# trained on `randomized` draws, chosen on the validation set, `lab` scored for the curves.
#
#   dahl-gym sweep agents/sweeps/ppo-long.yml
out: runs/ppo-long
seeds: [0]
baselines: [pd-dahl]
algos: [ppo]
scenarios: [randomized]
eval_scenario: randomized
report_scenarios: [lab]
reference: family-heldout
steps: 100000000
budget_min: 15
hp: {}
workers: 1
evaluate:
  scenarios: [lab, paper, lab-sensing, randomized, dahl_gym/data/scenarios/rig-a.yaml, dahl_gym/data/scenarios/rig-b.yaml]
  seeds: 5
  baselines: [pd-dahl, pd-dahl+dob]
