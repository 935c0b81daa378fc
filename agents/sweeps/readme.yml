# The README's results: residual SAC on pd-dahl (the best baseline on lab) with the
# defaults of agents/hyperparams/sac.yml (the observation holds the disturbance
# observer's estimate; the mismatch gate at 0.05 of the residual bound; bound 0.2 of the
# torque limit, learning rate 1e-4, 8 selection trajectories), trained on a
# mixture of rows: 2 on the lab rig and 2 on per-episode randomized draws, all on the
# held-out family references (the paper trajectory is never seen in training nor in model
# selection); 5 seeds, 15 min wall clock each, two runs at a time on the 2-core machine.
# Then the baselines, the disturbance-observer reference and the policies on lab, paper,
# an unseen randomized draw per seed and the model-matched lab plant.
#
#   dahl-gym sweep agents/sweeps/readme.yml
out: runs/readme
seeds: [0, 1, 2, 3, 4]
baselines: [pd-dahl]
algos: [sac]
scenarios: ["lab:2,randomized:2"]
eval_scenario: lab
reference: family-heldout
steps: 1000000          # upper bound; the budget stops first
budget_min: 15
hp: {}                  # agents/hyperparams/sac.yml as is
workers: 2
evaluate:
  scenarios: [lab, paper, randomized, lab-matched]
  seeds: 5
  baselines: [id-static, id-dahl, pd-static, pd-dahl, pd-dahl+dob]
