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
  NeedleTarget3D-v0: {eval_freq: 40000, n_eval_envs: 64}

# The 3-D task (needle-gym train --env NeedleTarget3D-v0; scenarios obstacles, curvature-unknown, ...): decisions of
# 1 s (action_repeat 10 periods of 0.1 s, 60-120 decisions an episode), the filter of the study's model-based rows
# (robust-ukf with the curvature state, whose kappa_ratio and sd enter the observation); the env's own reward
# (progress toward the target, bonus and penalty) scaled by 0.1, no floor (its penalty is bounded: -100). The pilot
# (obstacles, seed 0): no success in the first 200k decisions, 23 % at 440k with 3 mm mean targeting error; 128
# envs keep the batched filter's cost per period low (13-20k periods/s on one core against 12k with 32 envs);
# gamma 0.995 / lambda 0.98 carry the final targeting error back over an episode's ~90 decisions. Raw
# measurements: needle-gym train --obs measurement --history 6 --history-stride 10 --history-reduce mean (six 1 s
# means of the frames, 6 mm of insertion).
NeedleTarget3D-v0:
  n_envs: 128
  n_timesteps: !!float 6e5
  policy: MlpPolicy
  env_kwargs: {obs_mode: estimate, filter: robust-ukf, estimate_curvature: true}
  env_wrapper:
    - needle_gym.rl.wrappers.repeat_and_history: {action_repeat: 10, history: 1, measurement_history: 6}
  vec_env_wrapper:
    - needle_gym.rl.wrappers.TrainingReward: {scale: 0.1}
  normalize: {norm_obs: true, norm_reward: false, clip_obs: 10.0}
  n_steps: 64
  batch_size: 1024
  n_epochs: 10
  gamma: 0.995
  gae_lambda: 0.98
  learning_rate: 3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: {net_arch: [64, 64], log_std_init: -1.0}
