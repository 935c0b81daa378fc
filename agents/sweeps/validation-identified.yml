# The validation sweep for residuals around the IDENTIFIED lab model (docs/results/learning.md,
# "Around an identified model"): what a lab with its own arm does. Training on
# per-episode draws of the `randomized` ranges around the identified model
# (agents/sweeps/lab-identified.yaml, held-out family references), the baseline and its
# observer on the identified model; every choice made ONLY on the validation set: 8 rigs
# of that same scenario with the fixed seeds 1000003+i on held-out family trajectories
# (summary.json "best_validation_l2t", against the baseline and +dob levels recorded on the
# same rows). `lab` is scored for the learning curves only, never for a choice.
# TQC (the best algorithm of agents/sweeps/validation.yml), one seed each, the same 20 000
# env steps each (a budget in steps, so that the comparison does not depend on the load of
# the shared machine; about 4 min of TQC on an idle core).
#
#   (the identified model: agents/sweeps/lab-identified-model.yaml, committed)
#   dahl-gym sweep agents/sweeps/validation-identified.yml
out: runs/validation-identified
seeds: [0]
baselines: [pd-dahl]
algos: [tqc]
scenarios: [agents/sweeps/lab-identified.yaml]
eval_scenario: agents/sweeps/lab-identified.yaml
report_scenarios: [lab]
reference: family-heldout
budget_min: null
steps: 20000
hp: {}
variants:   # every value explicit
  plain: {model: agents/sweeps/lab-identified-model.yaml, compensate_disturbance: false}
  ondob: {model: agents/sweeps/lab-identified-model.yaml, compensate_disturbance: true}
  plain-ramp: {model: agents/sweeps/lab-identified-model.yaml, compensate_disturbance: false, residual_ramp: true}
  ondob-ramp: {model: agents/sweeps/lab-identified-model.yaml, compensate_disturbance: true, residual_ramp: true}
workers: 2
# Result (2026-12-17, best_validation_l2t on the 8 validation rigs; TQC, one seed, 20 000 env steps):
#   plain (residual on the identified pd-dahl)             0.03119  (baseline 0.09494, +dob 0.04458)
#   ondob (compensate_disturbance: on identified +dob)     0.03060  <- chosen
#   plain-ramp                                             0.03844
#   ondob-ramp                                             0.03678  (its fresh policy, +dob ramped: 0.04747)
# The ramp (a first-order hold of the residual, for smoother torque) costs 20-23 % here: not kept.
# A first try of plain and ondob at 4 min wall clock on the loaded machine (10 000 steps):
# 0.03071 and 0.03060.
