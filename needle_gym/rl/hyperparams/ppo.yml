# PPO hyperparameters for NeedleSteering-v0 in rl-baselines3-zoo's format (flat keys per env id), read by both
#   python -m rl_zoo3.train --algo ppo --env NeedleSteering-v0 --gym-packages needle_gym --conf-file <this file>
#   needle-gym train --algo ppo            (needle_gym.rl.config.TrainConfig.build: the same entry, translated)
# Timesteps count decisions (SB3 timesteps summed over envs); one decision holds the action for action_repeat
# control periods of 0.05 s. Every scenario uses this entry; see sac.yml for the wrappers and the scenario.
NeedleSteering-v0:
  n_envs: 16
  n_timesteps: !!float 5e5
  policy: MlpPolicy
  env_kwargs: {obs_mode: estimate, filter: asvd-ukf}   # the env's defaults: see sac.yml
  env_wrapper:
    - needle_gym.rl.wrappers.repeat_and_history: {action_repeat: 10, history: 1, measurement_history: 10}
  vec_env_wrapper:
    - needle_gym.rl.wrappers.TrainingReward: {scale: 0.01, floor: -100.0}   # see sac.yml
  normalize: {norm_obs: true, norm_reward: false, clip_obs: 10.0}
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

# Settings of the project's trainer that the zoo takes on its command line instead
# (--eval-freq 20000 --eval-episodes 16 --n-eval-envs 16); the zoo reads only the env id's entry above.
needle-gym-trainer:
  NeedleSteering-v0: {eval_freq: 20000, n_eval_envs: 16}
