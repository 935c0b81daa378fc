# TD3 on the residual env (rl-zoo3 style; override with --hp key=value).
DahlArmResidual-v0:
  policy: MlpPolicy
  learning_rate: 3.0e-4     # chosen on validation (agents/sweeps/validation.yml, validation L2_T vs the baseline, one seed x 3 min: 3e-4 -52.7 %, 1e-3 -48.1 %; both with bound 0.1 and 4 rows)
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
  eval_episodes: 8          # the validation set: the same 8 rigs for every algorithm (README 'How results are chosen')
  checkpoint_freq: 50000
  torch_threads: 1
  fast_learner: true        # skip gradient work SB3 discards (agents/training.py fast_learner; same updates): ~10 % faster
  # --- env arguments ---
  # action_period: the project's default (dahl_gym/defaults.py ACTION_PERIOD = 10 ms).
  # residual_scale: the project's default 0.2 (dahl_gym/defaults.py RESIDUAL_SCALE, +dob's bound), as every algorithm
  # (the validation runs of this file still had 0.1; the final runs use 0.2 so every algorithm has +dob's bound).
  observe_disturbance: true  # the observation ends with the disturbance observer's d_hat (which rig is this?)
  residual_gate: 0.05      # the residual acts only where d_hat's envelope exceeds 5 % of its bound (paper: never)
  observe_previous_action: true  # as sac.yml: chosen on SAC's validation runs (agents/sweeps/validation.yml), the same observation for every algorithm
  action_rate_penalty: 0.01  # (rad/s)^2 per unit squared action change: the residual's steps (its torque chatter) cost; as sac.yml and tqc.yml: chosen on their validation runs (agents/sweeps/validation-smooth.yml), the same for every algorithm
