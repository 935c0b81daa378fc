# Residual SAC on pd-dahl with the IDENTIFIED lab model (README "Your own arm:
# identification", the issue's item 4) against the one on the paper's model, same budget and
# settings as agents/sweeps/readme.yml (whose sac seeds 0 and 1 are the nominal runs); two
# seeds, 4 min each. Identify first:
#
#   dahl-gym identify --backend sim --scenario lab --out runs/identification/lab
#   dahl-gym sweep agents/sweeps/identified.yml
out: runs/readme
seeds: [0, 1]
baselines: [pd-dahl]
algos: [sac]
scenarios: [randomized]
eval_scenario: randomized
report_scenarios: [lab]
reference: family-heldout
steps: 1000000
budget_min: 4
hp: {}
variants:
  identified: {model: runs/identification/lab/model.yaml}
workers: 2
