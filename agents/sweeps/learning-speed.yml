# The validation sweep behind issue 32's learner defaults (docs/results/learning-speed.md):
# the same SAC (agents/hyperparams/sac.yml) on both backends and with smaller networks and
# more gradient steps per env step. Every job trains on per-episode `randomized` draws
# (held-out family references) and is scored ONLY on the validation set (8 `randomized`
# rigs, seeds 1000003+i, held-out family trajectories): evaluations.json's l2t every
# 5000 env steps, with the CPU seconds of the run so far (cpu_s: the time on a core of its
# own, which a wall clock on the shared machine is not). No test rig is scored.
# A fixed number of env steps per job, not a wall-clock budget: the machine was shared
# by 9 agents when this ran, so the runs' wall clocks measure the load, not the learner.
#
#   dahl-gym sweep agents/sweeps/learning-speed.yml
#   python -m benchmarks.learning_speed runs/learning-speed      # the table of docs/results/learning-speed.md
out: runs/learning-speed
seeds: [0]
baselines: [pd-dahl]
algos: [sac]
scenarios: [randomized]
eval_scenario: randomized
reference: family-heldout
steps: 30000
hp: {eval_freq: 5000}
variants:   # every value explicit, so a rerun repeats these runs whatever sac.yml says now
  torch256: {backend: torch, policy_kwargs.net_arch: [256, 256], batch_size: 256, gradient_steps: 1}   # the defaults before
  jax256: {backend: jax, policy_kwargs.net_arch: [256, 256], batch_size: 256, gradient_steps: 1}
  jax128: {backend: jax, policy_kwargs.net_arch: [128, 128], batch_size: 256, gradient_steps: 1}
  jax64: {backend: jax, policy_kwargs.net_arch: [64, 64], batch_size: 256, gradient_steps: 1}
  jax256-b128: {backend: jax, policy_kwargs.net_arch: [256, 256], batch_size: 128, gradient_steps: 1}
workers: 2
# Result (2026-12-24, one seed, 30 000 steps, load average 7-39; validation L2_T best / at 30k,
# agent steps per CPU s of the whole run, CPU min to 0.045; baseline 0.08581 on the same 8 rigs):
#   torch256     0.03287 / 0.03366, 183, 0.82      jax256   0.03443 / 0.03530, 201, 0.77
#   jax256-b128  0.03339 / 0.03339, 226, 1.15      jax128   0.04233 / 0.04233, 354, 0.93
#   jax64        0.04371 / 0.04371, 492, 1.02
# -> no default changed: the smaller networks learn less per step and reach the level later in
# CPU time; the JAX backend and batch 128 are within one seed's noise (docs/results/learning-speed.md).
