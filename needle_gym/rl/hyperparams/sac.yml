# SAC hyperparameters for NeedleSteering-v0 (rl-baselines3-zoo layout: env id, then scenario; "default" applies to
# every scenario and the scenario's entry is merged over it). Timesteps count decisions (SB3 timesteps summed over
# envs); one decision holds the action for env_kwargs.action_repeat control periods of 0.05 s.
NeedleSteering-v0:
  default:
    n_envs: 8
    n_timesteps: 2.0e5
    policy: MlpPolicy
    env_kwargs:
      obs_mode: estimate
      filter: asvd-ukf
      action_repeat: 10        # 0.5 s holds
      history: 1               # stacked frames for estimate / state observations
      measurement_history: 10  # stacked frames for raw measurements (no filter)
    # observations normalised by VecNormalize; rewards by a fixed scale with the termination charge floored
    # (needle_gym.rl.wrappers.TrainingReward): VecNormalize's running reward variance never forgets the huge
    # termination charges of early exploration (trials: floor -100 reached 0.95-0.97x FL on true states in
    # 150k decisions; floor -1000 diverged to 2.4x; VecNormalize rewards with clip 10 oscillated 1.5-6 mm)
    normalize: {norm_obs: true, norm_reward: false, clip_obs: 10.0}
    reward: {scale: 0.01, floor: -100.0}
    eval_freq: 10000
    n_eval_envs: 16
    learning_rate: 3.0e-4
    buffer_size: 200000
    learning_starts: 2000
    batch_size: 256
    gamma: 0.99
    tau: 0.01
    train_freq: 1
    gradient_steps: 2
    ent_coef: auto
    policy_kwargs: {net_arch: [64, 64]}
  paper-table3: {}
