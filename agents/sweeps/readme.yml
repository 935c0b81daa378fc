# The 4-minute learning results (docs/results/learning.md keeps the 15-minute ones): every
# algorithm on pd-dahl with its
# agents/hyperparams/<algo>.yml (chosen on the validation set by agents/sweeps/validation.yml),
# trained on per-episode `randomized` draws on held-out family references (never the lab rig,
# never the paper trajectory), the best model chosen on the validation set (8 randomized rigs,
# fixed seeds 1000003+i, held-out family trajectories); `lab` scored during training for the
# learning curves only. 5 seeds per algorithm, 4 min wall clock each (the session's compute:
# 25 jobs two at a time on the 2-core machine take about 55 minutes), then the test table:
# the paper trajectory on lab, paper, lab-sensing, unseen randomized draws (seeds 20000+i),
# rig-a and rig-b (rig files no training or validation run saw) and lab-matched.
#
#   dahl-gym sweep agents/sweeps/readme.yml
#   dahl-gym curves runs/readme-smooth/pd-dahl-{sac,tqc,crossq,td3,ppo}-randomized-s? --out runs/readme-smooth/curves.png
out: runs/readme-smooth   # runs/readme held the table before action_rate_penalty (git history of README.md)
seeds: [0, 1, 2, 3, 4]
baselines: [pd-dahl]
algos: [sac, tqc, crossq, td3, ppo]
scenarios: [randomized]
eval_scenario: randomized
report_scenarios: [lab]
reference: family-heldout
steps: 1000000          # upper bound; the budget stops first
budget_min: 4
hp: {}                  # agents/hyperparams/<algo>.yml as they are
workers: 2
evaluate:
  scenarios: [lab, paper, lab-sensing, randomized, dahl_gym/data/scenarios/rig-a.yaml, dahl_gym/data/scenarios/rig-b.yaml, lab-matched]
  seeds: 5
  baselines: [id-static, id-dahl, pd-static, pd-dahl, pd-dahl+dob]
