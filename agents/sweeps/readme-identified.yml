# The residual results around the IDENTIFIED lab model (docs/results/learning.md): what a lab with
# its own arm does. TQC on the identified
# pd-dahl + dob (compensate_disturbance, chosen on validation by
# agents/sweeps/validation-identified.yml, results in its comments), trained on per-episode
# draws of the `randomized` ranges around the identified model (agents/sweeps/lab-identified.yaml,
# held-out family references; never the lab rig, never the paper trajectory), the best model
# chosen on the validation set (8 rigs of that scenario, fixed seeds 1000003+i, held-out
# family trajectories); `lab` scored during training for the learning curves only.
# 5 seeds x 15 min wall clock, two at a time, then the test table (the paper trajectory).
#
#   dahl-gym sweep agents/sweeps/readme-identified.yml
#   dahl-gym curves runs/readme-identified-smooth/pd-dahl-tqc-ondob-lab-identified-s? --out runs/readme-identified-smooth/curves.png
out: runs/readme-identified-smooth   # runs/readme-identified: the runs before action_rate_penalty (git history of README.md)
seeds: [0, 1, 2, 3, 4]
baselines: [pd-dahl]
algos: [tqc]
scenarios: [agents/sweeps/lab-identified.yaml]
eval_scenario: agents/sweeps/lab-identified.yaml
report_scenarios: [lab]
reference: family-heldout
steps: 1000000          # upper bound; the budget stops first
budget_min: 15
hp: {}                  # agents/hyperparams/tqc.yml as it is, and the variant below
variants:
  ondob: {model: agents/sweeps/lab-identified-model.yaml, compensate_disturbance: true}
workers: 2
evaluate:
  scenarios: [lab, lab-sensing, lab-matched, paper]
  seeds: 5
  baselines: [pd-dahl, pd-dahl+dob]
  model: agents/sweeps/lab-identified-model.yaml
