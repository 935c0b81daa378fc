# Tight training ranges around the identified lab model (docs/results/learning.md, "Tight
# ranges"). NOT a clean test: the idea of tight ranges came from seeing lab's
# result with the wide ones (readme-identified.yml); the clean tests are
# identified-tight-rig-a.yml and identified-tight-rig-b.yml. The same recipe as there: TQC
# on top of the identified +dob (compensate_disturbance) from per-episode draws of
# agents/sweeps/lab-identified-tight.yaml (the rule is in that file), held-out family
# references, the best model chosen on 8 rigs of that scenario (seeds 1000003+i); lab on the
# paper trajectory scored during training for the curves only. 3 seeds x 30 000 env steps.
#
#   dahl-gym sweep agents/sweeps/identified-tight-lab.yml
out: runs/identified-tight/lab
seeds: [0, 1, 2]
baselines: [pd-dahl]
algos: [tqc]
scenarios: [agents/sweeps/lab-identified-tight.yaml]
eval_scenario: agents/sweeps/lab-identified-tight.yaml
report_scenarios: [lab]
reference: family-heldout
steps: 30000
budget_min: null
hp: {}                  # agents/hyperparams/tqc.yml as it is
variants:
  ondob: {model: agents/sweeps/lab-identified-model.yaml, compensate_disturbance: true}
workers: 2
evaluate:
  scenarios: [lab]
  seeds: 5
  baselines: [pd-dahl, pd-dahl+dob]
  model: agents/sweeps/lab-identified-model.yaml
# Result (2026-12-17; lab on the paper trajectory, each run's mean; docs/results/learning.md,
# "Tight ranges"):
#   identified pd-dahl+dob 0.02159; tight 0.0246, 0.0326, 0.0294; validation: +dob 0.0353, tight 0.0271-0.0289
