# The starting policies of the fine-tuning retest on rig-e (docs/results/finetuning.md; earlier
# rounds in git history):
# SAC on pd-dahl (agents/hyperparams/sac.yml as it is), trained in simulation on per-episode
# `randomized` draws of the nominal model, on the `sines-heldout` references (the paper
# trajectory's form with its constants drawn, the paper trajectory itself held out), the
# best model chosen on the validation set of the same family (8 randomized rigs, seeds
# 1000003+i, sines-heldout draws). 3 seeds, 120 000 agent steps each, two at a time (about
# 9 minutes on the 2-core machine, nothing else running). The budget is a step count, not
# wall clock, so the policies do not depend on the machine's speed; 120 000 is where the
# validation curves of the earlier 4-minute runs (115 752-119 368 steps) ended, each seed
# gaining under 3 % over its last 20 000 steps (validation only; docs/results/finetuning.md;
# earlier rounds in git history). No test table: the fine-tuning runs score these policies before
# and after.
#
#   dahl-gym sweep agents/sweeps/finetune-start.yml
#   dahl-gym curves runs/finetune-start/pd-dahl-sac-randomized-s? --out runs/finetune-start/curves.png
out: runs/finetune-start
seeds: [0, 1, 2]
baselines: [pd-dahl]
algos: [sac]
scenarios: [randomized]
eval_scenario: randomized
reference: sines-heldout
steps: 120000
hp: {}
workers: 2
