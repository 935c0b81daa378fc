# The validation sweep that chose the residual defaults (README "How results are chosen").
# Every job trains on per-episode `randomized` draws (held-out family references) and is
# scored, for the choice, ONLY on the validation set: the 8 `randomized` rigs with the fixed
# seeds 1000003+i on held-out family trajectories (summary.json "best_validation_l2t").
# `lab` is scored too (report_scenarios) for the learning curves, never for a choice.
# One seed per variant and 3 minutes each (the session's compute: 13 jobs, two at a time,
# about 20 minutes on the 2-core machine); the choice reads best_validation_l2t.
#
#   dahl-gym sweep agents/sweeps/validation.yml
#   dahl-gym curves runs/validation --out runs/validation/curves.png
out: runs/validation
seeds: [0]
baselines: [pd-dahl]
algos: [sac, tqc, crossq, td3, ppo]
scenarios: [randomized]
eval_scenario: randomized
report_scenarios: [lab]
reference: family-heldout
budget_min: 3
steps: 1000000
hp: {observe_previous_action: false}                           # the options below are tried one at a time
variants:   # every value explicit, so a rerun repeats these runs whatever agents/hyperparams/*.yml say now
  lr1e-4: {learning_rate: 1.0e-4, only: [sac, tqc]}              # sac.yml's value before the sweep
  lr3e-4: {learning_rate: 3.0e-4, only: [sac, tqc, crossq]}
  lr1e-3: {learning_rate: 1.0e-3, only: [crossq]}                # CrossQ's paper / sb3-contrib default
  # td3.yml and ppo.yml had a residual bound of 0.1 and 4 validation rows when this ran
  # (since then 0.2 and 8, as every algorithm: the lr chosen here is kept).
  lr1e-3-bound0.1: {learning_rate: 1.0e-3, residual_scale: 0.1, eval_episodes: 4, only: [td3]}
  lr3e-4-bound0.1: {learning_rate: 3.0e-4, residual_scale: 0.1, eval_episodes: 4, only: [td3, ppo]}
  lr1e-4-bound0.1: {learning_rate: 1.0e-4, residual_scale: 0.1, eval_episodes: 4, only: [ppo]}
  preview: {learning_rate: 1.0e-4, preview: [5, 10, 20, 40], only: [sac]}        # w_d over the next 5-40 ms
  period5: {learning_rate: 1.0e-4, action_period: 5, only: [sac]}                # a 5 ms action period
  prevact: {learning_rate: 1.0e-4, observe_previous_action: true, only: [sac]}   # the previous residual observed
workers: 2
# Result (2026-12-17, best_validation_l2t against the baseline on the same 8 validation rigs;
# one seed, 3 min each, 9 000-37 000 steps for the off-policy learners on the loaded machine):
#   sac   lr 1e-4 -58.6 %, 3e-4 -54.8 %            -> 1e-4
#   sac   + previous residual -62.8 %, + 5 ms period -61.5 %, + preview -60.1 % -> previous residual
#   tqc   lr 3e-4 -59.6 %, 1e-4 -55.6 %            -> 3e-4
#   crossq lr 3e-4 -45.4 %, 1e-3 -43.8 %           -> 3e-4
#   td3   lr 3e-4 -52.7 %, 1e-3 -48.1 %            -> 3e-4
#   ppo   lr 3e-4 -10.7 %, 1e-4 -6.7 %             -> 3e-4
# pd-dahl+dob on the same rigs: -54.7 % (0.03886 against 0.08581).
