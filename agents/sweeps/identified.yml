# Residual SAC on pd-dahl with the IDENTIFIED lab model (docs/results/identification.md, the
# issue's item 4) against the one on the paper's model, same budget and
# settings as agents/sweeps/readme.yml (whose sac seeds 0 and 1 are the nominal runs); two
# seeds, the same budget in env steps (34 000, the mean of those two nominal runs' 33 228 and
# 34 736 steps in their 4 minutes; steps rather than minutes so that the comparison does not
# depend on what else the machine is doing). Identify first:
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
steps: 34000
budget_min: null
hp: {}
variants:
  identified: {model: runs/identification/lab/model.yaml}
workers: 2
