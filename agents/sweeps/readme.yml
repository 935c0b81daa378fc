# The README's results: residual SAC on pd-dahl (the best baseline on lab), trained on
# `randomized` with the held-out family references, 5 seeds, 15 min wall clock each,
# two runs at a time on the 2-core machine; then every baseline and the policies on lab,
# paper, an unseen randomized draw per seed and the model-matched lab plant.
#
#   dahl-gym sweep agents/sweeps/readme.yml
out: runs/readme
seeds: [0, 1, 2, 3, 4]
baselines: [pd-dahl]
algos: [sac]
scenarios: [randomized]
eval_scenario: lab
reference: family-heldout
steps: 1000000          # upper bound; the budget stops first
budget_min: 15
hp: {}                  # agents/hyperparams/sac.yml as is
workers: 2
evaluate:
  scenarios: [lab, paper, randomized, lab-matched]
  seeds: 5
  baselines: [id-static, id-dahl, pd-static, pd-dahl]
