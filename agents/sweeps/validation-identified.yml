# The validation sweep for residuals around the IDENTIFIED lab model (README "Residual
# policies" > "Around the identified model"): what a lab with its own arm does. Training on
# per-episode draws of the `randomized` ranges around the identified model
# (agents/sweeps/lab-identified.yaml, held-out family references), the baseline and its
# observer on the identified model; every choice made ONLY on the validation set: 8 rigs
# of that same scenario with the fixed seeds 1000003+i on held-out family trajectories
# (summary.json "best_validation_l2t", against the baseline and +dob levels recorded on the
# same rows). `lab` is scored for the learning curves only, never for a choice.
# TQC (the best algorithm of agents/sweeps/validation.yml), one seed, 4 min each.
#
#   dahl-gym identify --backend sim --scenario lab --out runs/identification/lab
#   dahl-gym sweep agents/sweeps/validation-identified.yml
out: runs/validation-identified
seeds: [0]
baselines: [pd-dahl]
algos: [tqc]
scenarios: [agents/sweeps/lab-identified.yaml]
eval_scenario: agents/sweeps/lab-identified.yaml
report_scenarios: [lab]
reference: family-heldout
budget_min: 4
steps: 1000000
hp: {}
variants:   # every value explicit
  plain: {model: runs/identification/lab/model.yaml, compensate_disturbance: false}
  ondob: {model: runs/identification/lab/model.yaml, compensate_disturbance: true}
workers: 2
