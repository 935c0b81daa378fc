# CrossQ (sb3-contrib) on the residual env (rl-zoo3 style: one block per env id; `dahl-gym train --algo crossq
# --hp key=value` overrides any entry). CrossQ (Bhatt et al., ICLR 2024) is SAC without target networks,
# with BatchRenorm in actor and critic (the critic sees (s, a) and (s', a') in one batch) and a higher
# learning rate, at UTD 1 in the paper. Entries shared with SAC are sac.yml's unless CrossQ's own defaults
# (sb3-contrib / rl-zoo3 crossq.yml's MuJoCo block / the paper) differ, as said on each line. Starting
# values: the final ones are chosen on the validation set by the committed sweep.
DahlArmResidual-v0:
  # --- SB3-contrib CrossQ arguments (no tau: no target network) ---
  policy: MlpPolicy
  learning_rate: 3.0e-4     # chosen on validation (agents/sweeps/validation.yml, validation L2_T vs the baseline, one seed x 3 min: 3e-4 -45.4 %, 1e-3 (paper, sb3-contrib default) -43.8 %)
  buffer_size: 300000       # sac.yml's
  batch_size: 256           # paper / sb3-contrib default = sac.yml's
  gamma: 0.98               # sac.yml's (10 ms steps: ~0.5 s horizon)
  learning_starts: 2000     # sac.yml's (rl-zoo3 MuJoCo: 5000)
  train_freq: 1             # sac.yml's: with n_envs 4, one gradient step per 4 env steps (UTD 0.25; the
  gradient_steps: 1         # paper's UTD 1 is train_freq 1, gradient_steps 4 here: 4x the learner time)
  policy_delay: 3           # paper / sb3-contrib default / rl-zoo3 MuJoCo: one actor step per 3 critic steps
  ent_coef: auto_0.1        # sac.yml's: learned, from 0.1 (rewards ~1 per step after reward_scale)
  target_entropy: -2.0      # sac.yml's: keeps the exploration std near 0.09 of the residual bound
  policy_kwargs:
    # sb3-contrib default {pi: [256, 256], qf: [1024, 1024]}; paper and rl-zoo3 MuJoCo qf [2048, 2048].
    # The wide critic is what CrossQ's authors found to help, and most of the learner's time on 2 CPU
    # cores: 512 here. Measured CPU time per gradient step on 1 thread (a loaded machine, relative values):
    # SAC 256x256 1x, TQC 1.5x, CrossQ qf 512 3x, qf 1024 9x. The sweep tries 1024.
    net_arch: {pi: [256, 256], qf: [512, 512]}
    log_std_init: -3.0      # as sac.yml (= CrossQ's actor default): std 0.05 of the bound at the start
    batch_norm_momentum: 0.01   # sb3-contrib default (the paper's 0.99 in JAX's convention)
    renorm_warmup_steps: 100000 # sb3-contrib default: plain batch norm for the first 100k updates
    # Adam betas: CrossQPolicy's default (0.5, 0.999), the paper's (written out: setting optimizer_kwargs replaces it).
    optimizer_kwargs: {betas: [0.5, 0.999], fused: true}  # + torch's fused Adam (same update rule)
  # --- dahl-gym training keys (not SB3 arguments): sac.yml's ---
  n_envs: 4                 # rows of the batched residual env
  n_timesteps: 1000000      # default --steps (the wall-clock --budget-min usually stops first)
  reward_scale: 100.0       # rewards are -||w~||^2 in (rad/s)^2 (~1e-2): scaled for the critic
  normalize: false          # the env's observation is already scaled (BatchRenorm normalises it too)
  zero_init_actor: true     # last layer of the actor mean = 0, log-std head = log_std_init: a fresh policy is the baseline
  eval_freq: 10000          # env steps between evaluations (L2_T on the eval scenario)
  eval_episodes: 8          # held-out family trajectories (fixed seeds) per evaluation
  checkpoint_freq: 50000    # env steps between checkpoints
  torch_threads: 1          # two runs side by side on 2 cores (a sweep's workers)
  fast_learner: true         # skip gradient work SB3 discards (agents/training.py fast_learner; same updates): ~10 % faster
  # --- env arguments: sac.yml's ---
  # residual_scale and action_period: the project's defaults (dahl_gym/defaults.py RESIDUAL_SCALE = 0.2,
  # ACTION_PERIOD = 10 ms), as in sac.yml.
  observe_disturbance: true  # the observation ends with the disturbance observer's d_hat (which rig is this?)
  residual_gate: 0.05       # the residual acts only where d_hat's envelope exceeds 5 % of its bound (paper: never)
  observe_previous_action: true  # as sac.yml: chosen on SAC's validation runs (agents/sweeps/validation.yml), the same observation for every algorithm
  action_rate_penalty: 0.01  # (rad/s)^2 per unit squared action change: the residual's steps (its torque chatter) cost; as sac.yml and tqc.yml: chosen on their validation runs (agents/sweeps/validation-smooth.yml), the same for every algorithm
