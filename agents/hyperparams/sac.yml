# SAC on the residual env (rl-zoo3 style: one block per env id; `dahl-gym train --hp key=value`
# overrides any entry, dotted keys reach into policy_kwargs, e.g. --hp policy_kwargs.net_arch=[64,64]).
# These are the defaults behind the learning results (docs/results/learning.md).
DahlArmResidual-v0:
  # --- SB3 SAC arguments ---
  policy: MlpPolicy
  learning_rate: 1.0e-4     # chosen on validation (agents/sweeps/validation.yml, validation L2_T vs the baseline, one seed x 3 min: 1e-4 -58.6 %, 3e-4 -54.8 %)
  buffer_size: 300000
  batch_size: 256
  gamma: 0.98              # 10 ms steps: ~0.5 s horizon
  tau: 0.01
  learning_starts: 2000
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto_0.1       # learned, from 0.1 (rewards are ~1 per step after reward_scale)
  target_entropy: -2.0     # keeps the exploration std near 0.09 of the residual bound
  policy_kwargs:
    net_arch: [256, 256]
    log_std_init: -3.0     # small initial exploration: the log-std head starts at -3 (std 0.05 of the bound)
    optimizer_kwargs: {fused: true}  # torch's fused Adam (one kernel for all parameters on CPU): same update rule
  # --- dahl-gym training keys (not SB3 arguments) ---
  n_envs: 4                # rows of the batched residual env
  n_timesteps: 1000000     # default --steps (the wall-clock --budget-min usually stops first)
  reward_scale: 100.0      # rewards are -||w~||^2 in (rad/s)^2 (~1e-2): scaled for the critic
  normalize: false         # the env's observation is already scaled
  zero_init_actor: true    # last layer of the actor mean = 0: a fresh policy is the baseline
  eval_freq: 10000         # env steps between evaluations (L2_T on the eval scenario)
  eval_episodes: 8         # held-out family trajectories (fixed seeds) per evaluation
  checkpoint_freq: 50000   # env steps between checkpoints
  torch_threads: 1         # two runs side by side on 2 cores (a sweep's workers): 2 threads each is slower
  fast_learner: true       # skip gradient work SB3 discards (agents/training.py fast_learner; same updates): ~10 % faster
  # --- env arguments ---
  # residual_scale (residual bound, x torque limit) and action_period are not set here: they are
  # the project's defaults, dahl_gym/defaults.py RESIDUAL_SCALE = 0.2 (3 / 0.8 Nm; lab's joint-2
  # disturbance reaches 0.66 Nm; also the +dob bound) and ACTION_PERIOD = 10 ms.
  observe_disturbance: true  # the observation ends with the disturbance observer's d_hat (which rig is this?)
  residual_gate: 0.05      # the residual acts only where d_hat's envelope exceeds 5 % of its bound (paper: never)
  observe_previous_action: true  # chosen on validation (agents/sweeps/validation.yml, validation L2_T vs the baseline, one seed x 3 min: previous residual -62.8 %, 5 ms period -61.5 %, preview -60.1 %, none -58.6 %)
  action_rate_penalty: 0.01  # (rad/s)^2 per unit squared action change: the residual's steps (its torque chatter) cost; chosen on validation (agents/sweeps/validation-smooth.yml: the lowest validation L2_T among penalties whose best model keeps joint 1's dtau within 1.5x the baseline's; one seed x 3 min, SAC: 0 -> dtau1 2.11x, L2_T 0.03132; 0.01 -> 1.35x, 0.03298; 0.03 -> 1.18x, 0.03491; 0.1 -> 1.13x, 0.05303)

