# TD3 on the residual env (rl-zoo3 style; override with --hp key=value).
DahlArmResidual-v0:
  policy: MlpPolicy
  learning_rate: 1.0e-3
  buffer_size: 300000
  batch_size: 256
  gamma: 0.98
  tau: 0.005
  learning_starts: 2000
  train_freq: 1
  gradient_steps: 1
  policy_delay: 2
  target_policy_noise: 0.05
  target_noise_clip: 0.1
  policy_kwargs:
    net_arch: [256, 256]
    optimizer_kwargs: {fused: true}  # torch's fused Adam (one kernel for all parameters on CPU): same update rule
  # --- dahl-gym training keys ---
  noise_type: normal       # exploration noise on the action (NormalActionNoise)
  noise_std: 0.05          # small: the fresh policy is the baseline plus 5 % of the residual bound
  n_envs: 4
  n_timesteps: 1000000
  reward_scale: 100.0
  normalize: false
  zero_init_actor: true
  eval_freq: 10000
  eval_episodes: 4
  checkpoint_freq: 50000
  torch_threads: 1
  fast_learner: true        # skip gradient work SB3 discards (agents/training.py fast_learner; same updates): ~10 % faster
  # --- env arguments ---
  # action_period: the project's default (dahl_gym/defaults.py ACTION_PERIOD = 10 ms).
  residual_scale: 0.1      # residual bound, x torque limit; not dahl_gym/defaults.py's 0.2 (SAC's): this file's runs used 0.1
  observe_disturbance: true  # the observation ends with the disturbance observer's d_hat (which rig is this?)
  residual_gate: 0.05      # the residual acts only where d_hat's envelope exceeds 5 % of its bound (paper: never)
