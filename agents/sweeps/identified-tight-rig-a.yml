# Tight against wide training ranges around an identified model, on a rig no training or
# validation run sees (docs/results/learning.md, "Tight ranges"). The rig is
# identified (agents/sweeps/rig-a-identified-model.yaml, committed), the baseline and its
# observer get that model, and TQC learns on top of the +dob (compensate_disturbance, as in
# readme-identified.yml) from per-episode draws of either
#   wide:  the randomized ranges around the model (agents/sweeps/rig-a-identified.yaml), or
#   tight: ranges as wide as identification's measured error, and the rig's own hardware
#          (agents/sweeps/rig-a-identified-tight.yaml; the rule is in that file);
# held-out family references. Both choose their best model on the SAME validation set: 8
# rigs of the tight scenario (the lab's best belief about its arm), seeds 1000003+i.
# rig-a itself, on the paper trajectory, is the test: scored during training for the curves
# only. 3 seeds x 30 000 env steps (a budget in steps: the comparison does not depend on
# the shared machine's load), two at a time.
#
#   dahl-gym sweep agents/sweeps/identified-tight-rig-a.yml
out: runs/identified-tight/rig-a
seeds: [0, 1, 2]
baselines: [pd-dahl]
algos: [tqc]
scenarios: [agents/sweeps/rig-a-identified.yaml, agents/sweeps/rig-a-identified-tight.yaml]
eval_scenario: agents/sweeps/rig-a-identified-tight.yaml
report_scenarios: [dahl_gym/data/scenarios/rig-a.yaml]
reference: family-heldout
steps: 30000
budget_min: null
hp: {}                  # agents/hyperparams/tqc.yml as it is
variants:
  ondob: {model: agents/sweeps/rig-a-identified-model.yaml, compensate_disturbance: true}
workers: 2
evaluate:
  scenarios: [dahl_gym/data/scenarios/rig-a.yaml]
  seeds: 5
  baselines: [pd-dahl, pd-dahl+dob]
  model: agents/sweeps/rig-a-identified-model.yaml
# Result (2026-12-17; rig-a on the paper trajectory, each run's mean; docs/results/learning.md,
# "Tight ranges"):
#   identified pd-dahl+dob 0.02468; wide 0.0286, 0.0421, 0.0252; tight 0.0219, 0.0328, 0.0323
#   validation (8 tight rigs): +dob 0.0329; wide 0.0230-0.0255; tight 0.0206-0.0229
