# The 15-minute learning results (docs/results/learning.md): the five algorithms on
# pd-dahl with agents/hyperparams/<algo>.yml (chosen on the validation set by agents/sweeps/validation.yml
# and validation-smooth.yml), trained on per-episode `randomized` draws on held-out family references (never the lab rig,
# never the paper trajectory), the best model chosen on the validation set (8 randomized rigs,
# fixed seeds 1000003+i, held-out family trajectories); `lab` scored during training for the
# learning curves only. All five algorithms, 5 seeds x 15 min wall clock each, the issue's budget
# (25 jobs two at a time: about 3.3 h; SAC and TQC, the two best on the validation set at 4 min,
# readme.yml: TQC 0.0311, SAC 0.0323, TD3 0.0334 rad/s, were run first, TD3, CrossQ and PPO a
# session later by the same file; finished runs are skipped), then the test table:
# the paper trajectory on lab, paper, lab-sensing, unseen randomized draws (seeds 20000+i),
# rig-a and rig-b (rig files no training or validation run saw) and lab-matched.
#
#   dahl-gym sweep agents/sweeps/readme-15min.yml
#   dahl-gym curves runs/readme-15min/pd-dahl-{sac,tqc,td3,crossq,ppo}-randomized-s? --out runs/readme-15min/curves.png
out: runs/readme-15min
seeds: [0, 1, 2, 3, 4]
baselines: [pd-dahl]
algos: [sac, tqc, td3, crossq, ppo]
scenarios: [randomized]
eval_scenario: randomized
report_scenarios: [lab]
reference: family-heldout
steps: 100000000        # upper bound; the budget stops first (PPO makes ~1.5 M steps in 15 min)
budget_min: 15
hp: {}                  # agents/hyperparams/<algo>.yml as they are
workers: 2
evaluate:
  scenarios: [lab, paper, lab-sensing, randomized, dahl_gym/data/scenarios/rig-a.yaml, dahl_gym/data/scenarios/rig-b.yaml, lab-matched]
  seeds: 5
  baselines: [id-static, id-dahl, pd-static, pd-dahl, pd-dahl+dob]
