# PPO on the residual env (rl-zoo3 style; override with --hp key=value).
DahlArmResidual-v0:
  policy: MlpPolicy
  learning_rate: 3.0e-4     # chosen on validation (agents/sweeps/validation.yml, validation L2_T vs the baseline, one seed x 3 min: 3e-4 -10.7 %, 1e-4 -6.7 %; both with bound 0.1 and 4 rows)
  n_steps: 512             # per env row: 8 x 512 = 4096 steps per update
  batch_size: 256
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: {pi: [64, 64], vf: [256, 256]}
    log_std_init: -3.0
    ortho_init: true
  # --- dahl-gym training keys ---
  n_envs: 8
  n_timesteps: 2000000
  reward_scale: 100.0
  normalize: true          # VecNormalize of the observation (not the reward); exported with the policy
  zero_init_actor: true
  eval_freq: 20000
  eval_episodes: 8          # the validation set: the same 8 rigs for every algorithm (README 'How results are chosen')
  checkpoint_freq: 100000
  torch_threads: 1
  # --- env arguments ---
  # action_period: the project's default (dahl_gym/defaults.py ACTION_PERIOD = 10 ms).
  # residual_scale: the project's default 0.2 (dahl_gym/defaults.py RESIDUAL_SCALE, +dob's bound), as every algorithm
  # (the validation runs of this file still had 0.1; the final runs use 0.2 so every algorithm has +dob's bound).
  observe_disturbance: true  # the observation ends with the disturbance observer's d_hat (which rig is this?)
  residual_gate: 0.05      # the residual acts only where d_hat's envelope exceeds 5 % of its bound (paper: never)
  observe_previous_action: true  # as sac.yml: chosen on SAC's validation runs (agents/sweeps/validation.yml), the same observation for every algorithm
  action_rate_penalty: 0.01  # (rad/s)^2 per unit squared action change: the residual's steps (its torque chatter) cost; as sac.yml and tqc.yml: chosen on their validation runs (agents/sweeps/validation-smooth.yml), the same for every algorithm
