# PPO hyperparameters for NeedleSteering-v0 (rl-baselines3-zoo layout: env id, then scenario; "default" applies to
# every scenario and the scenario's entry is merged over it). Timesteps count decisions (SB3 timesteps summed over
# envs); one decision holds the action for env_kwargs.action_repeat control periods of 0.05 s.
NeedleSteering-v0:
  default:
    n_envs: 16
    n_timesteps: 5.0e5
    policy: MlpPolicy
    env_kwargs:
      obs_mode: estimate
      filter: asvd-ukf
      action_repeat: 10
      history: 1
      measurement_history: 10
    normalize: {norm_obs: true, norm_reward: false, clip_obs: 10.0}
    reward: {scale: 0.01, floor: -100.0}   # see sac.yml
    eval_freq: 20000
    n_eval_envs: 16
    n_steps: 256
    batch_size: 256
    n_epochs: 10
    gamma: 0.99
    gae_lambda: 0.95
    learning_rate: 3.0e-4
    clip_range: 0.2
    ent_coef: 0.0
    max_grad_norm: 0.5
    policy_kwargs: {net_arch: [64, 64], log_std_init: -1.0}
  paper-table3: {}
