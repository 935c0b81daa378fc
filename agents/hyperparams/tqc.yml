# TQC (sb3-contrib) on the residual env (rl-zoo3 style: one block per env id; `dahl-gym train --algo tqc
# --hp key=value` overrides any entry). TQC is SAC with distributional critics whose top quantiles are
# dropped (Kuznetsov et al. 2020): the SAC entries below are sac.yml's (this project's SAC defaults), the
# TQC entries sb3-contrib's / the paper's defaults. Starting values: the final ones are chosen on the
# validation set by the committed sweep.
DahlArmResidual-v0:
  # --- SB3-contrib TQC arguments ---
  policy: MlpPolicy
  learning_rate: 3.0e-4     # chosen on validation (agents/sweeps/validation.yml, validation L2_T vs the baseline, one seed x 3 min: 3e-4 -59.6 %, 1e-4 (sac.yml's) -55.6 %); sb3-contrib's default
  buffer_size: 300000       # sac.yml's (= rl-zoo3 tqc.yml's Bullet envs)
  batch_size: 256           # sac.yml's = sb3-contrib's default
  gamma: 0.98               # sac.yml's (10 ms steps: ~0.5 s horizon; rl-zoo3 tqc.yml's Bullet envs too)
  tau: 0.01                 # sac.yml's (sb3-contrib default 0.005, rl-zoo3 Bullet 0.02)
  learning_starts: 2000     # sac.yml's
  train_freq: 1             # sac.yml's: with n_envs 4, one gradient step per 4 env steps (UTD 0.25)
  gradient_steps: 1
  ent_coef: auto_0.1        # sac.yml's: learned, from 0.1 (rewards ~1 per step after reward_scale)
  target_entropy: -2.0      # sac.yml's: keeps the exploration std near 0.09 of the residual bound
  top_quantiles_to_drop_per_net: 2  # TQC paper / sb3-contrib default (d = 2 of 25 per critic)
  policy_kwargs:
    net_arch: [256, 256]    # sac.yml's (= sb3-contrib's default for TQC)
    log_std_init: -3.0      # as sac.yml: the log-std head starts at -3 (std 0.05 of the bound)
    n_quantiles: 25         # TQC paper / sb3-contrib default
    n_critics: 2            # sb3-contrib default (the paper uses 5 on MuJoCo: 2.5x the critic cost on 2 cores)
    optimizer_kwargs: {fused: true}  # torch's fused Adam (one kernel for all parameters on CPU): same update rule
  # --- dahl-gym training keys (not SB3 arguments): sac.yml's ---
  n_envs: 4                 # rows of the batched residual env
  n_timesteps: 1000000      # default --steps (the wall-clock --budget-min usually stops first)
  reward_scale: 100.0       # rewards are -||w~||^2 in (rad/s)^2 (~1e-2): scaled for the critic
  normalize: false          # the env's observation is already scaled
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
  action_rate_penalty: 0.01  # (rad/s)^2 per unit squared action change: the residual's steps (its torque chatter) cost; chosen on validation (agents/sweeps/validation-smooth.yml: the lowest validation L2_T among penalties whose best model keeps joint 1's dtau within 1.5x the baseline's; one seed x 3 min, TQC: 0 -> dtau1 2.76x, L2_T 0.02968; 0.01 -> 1.29x, 0.03082; 0.03 -> 1.16x, 0.03590; 0.1 -> 1.08x, 0.06465)
