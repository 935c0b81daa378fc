# PPO at twice the issue's budget (docs/results/learning.md, the PPO at 30 min rows):
# PPO is not competitive at 15 min (agents/sweeps/readme-15min.yml: validation mean 0.0425
# rad/s against +dob's 0.0389, the curve still falling), so the same five seeds with the same
# agents/hyperparams/ppo.yml run for 30 min wall clock each, two at a time, as every other
# sweep. Same protocol: trained on per-episode `randomized` draws on held-out family
# references, the best model chosen on the validation set (8 randomized rigs, fixed seeds),
# `lab` scored during training for the learning curves only.
#
# The rule, written before the runs: PPO is called competitive at a budget when the mean
# validation L2_T of its five chosen models is at or below +dob's validation level (0.0389);
# the curve (dahl-gym curves, below) gives the minute where the mean crosses it. The test
# table is read only to report. The ensemble of the five (`ppo x5`, 30 min) is scored by the
# rule of agents/sweeps/ensembles-15min.md (supported when its validation L2_T is below its
# members' mean), by the commands below.
#
#   dahl-gym sweep agents/sweeps/ppo-30min.yml
#   dahl-gym curves runs/ppo-30min/pd-dahl-ppo-randomized-s? --out runs/ppo-30min/curves.png
#   dahl-gym export runs/ppo-30min/pd-dahl-ppo-randomized-s? --out runs/ppo-30min/ensembles/ppo-x5.npz
#   dahl-gym validate runs/ppo-30min/pd-dahl-ppo-randomized-s? runs/ppo-30min/ensembles/ppo-x5.npz --out runs/ppo-30min/ensembles/validation.json
#   dahl-gym evaluate runs/ppo-30min/ensembles/ppo-x5.npz --scenarios lab,paper,lab-sensing,randomized,dahl_gym/data/scenarios/rig-a.yaml,dahl_gym/data/scenarios/rig-b.yaml --seeds 5 --baselines pd-dahl,pd-dahl+dob --out runs/ppo-30min/ensembles
out: runs/ppo-30min
seeds: [0, 1, 2, 3, 4]
baselines: [pd-dahl]
algos: [ppo]
scenarios: [randomized]
eval_scenario: randomized
report_scenarios: [lab]
reference: family-heldout
steps: 100000000        # upper bound; the budget stops first (~4 M steps in 30 min)
budget_min: 30
hp: {}                  # agents/hyperparams/ppo.yml as it is
workers: 2
evaluate:
  scenarios: [lab, paper, lab-sensing, randomized, dahl_gym/data/scenarios/rig-a.yaml, dahl_gym/data/scenarios/rig-b.yaml, lab-matched]
  seeds: 5
  baselines: [pd-dahl, pd-dahl+dob]
# Results (2026-12-23; docs/results/learning.md, "PPO at 30 min"): validation (dahl-gym validate)
# 0.03628, 0.03702,
# 0.03363, 0.04179, 0.03471, mean 0.0367 <= 0.0389: competitive on validation (4/5 seeds
# reach +dob's level, at 12.6-28.4 min); ppo x5 0.03248 (supported). Test, read after:
# lab 0.07230 +- 0.00693 (ppo x5 0.06801) against +dob 0.04272; no seed beats +dob on a held-out sample.
