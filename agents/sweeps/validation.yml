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
hp: {}
variants:
  base: {}                                                     # agents/hyperparams/<algo>.yml as is
  lr3e-4: {learning_rate: 3.0e-4, only: [sac, tqc, crossq, td3]}  # each off-policy learner's other learning rate
  lr1e-4: {learning_rate: 1.0e-4, only: [ppo]}
  preview: {preview: [5, 10, 20, 40], only: [sac]}             # w_d over the next 5-40 ms
  period5: {action_period: 5, only: [sac]}                     # a 5 ms action period (the baseline's torque every 1 ms)
  prevact: {observe_previous_action: true, only: [sac]}        # the previous residual in the observation
workers: 2
