# SAC hyperparameters for NeedleSteering-v0 in rl-baselines3-zoo's format (flat keys per env id), read by both
#   python -m rl_zoo3.train --algo sac --env NeedleSteering-v0 --gym-packages needle_gym --conf-file <this file>
#   needle-gym train --algo sac            (needle_gym.rl.config.TrainConfig.build: the same entry, translated)
# Timesteps count decisions (SB3 timesteps summed over envs); one decision holds the action for action_repeat
# control periods of 0.05 s. Every scenario uses this entry (the zoo keys by env id only): the scenario is an env
# keyword (zoo: --env-kwargs scenario:"'outliers-dropouts'"; needle-gym train: --scenario).
NeedleSteering-v0:
  n_envs: 8
  n_timesteps: !!float 2e5
  policy: MlpPolicy
  # the env's defaults, kept so: rl-zoo 2.x gives its eval env the YAML's env_kwargs only when --env-kwargs is
  # given (else the env's defaults); choose others with --env-kwargs, which reaches the eval env and enjoy too
  env_kwargs: {obs_mode: estimate, filter: asvd-ukf}
  # decisions of 0.5 s (action_repeat 10 periods) with the observation history inside them, applied inside the
  # zoo's Monitor so that every episode length (training log, eval, enjoy) counts decisions;
  # history: stacked frames of estimate / state observations; measurement_history: of raw measurements (no filter)
  env_wrapper:
    - needle_gym.rl.wrappers.repeat_and_history: {action_repeat: 10, history: 1, measurement_history: 10}
  # observations normalised by VecNormalize; rewards by a fixed scale with the termination charge floored
  # (needle_gym.rl.wrappers.TrainingReward): VecNormalize's running reward variance never forgets the huge
  # termination charges of early exploration (trials: floor -100 reached 0.95-0.97x FL on true states in
  # 150k decisions; floor -1000 diverged to 2.4x; VecNormalize rewards with clip 10 oscillated 1.5-6 mm)
  vec_env_wrapper:
    - needle_gym.rl.wrappers.TrainingReward: {scale: 0.01, floor: -100.0}
  normalize: {norm_obs: true, norm_reward: false, clip_obs: 10.0}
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

# Settings of the project's trainer that the zoo takes on its command line instead
# (--eval-freq 10000 --eval-episodes 16 --n-eval-envs 16); the zoo reads only the env id's entry above.
needle-gym-trainer:
  NeedleSteering-v0: {eval_freq: 10000, n_eval_envs: 16}
  NeedleTarget3D-v0: {eval_freq: 40000, n_eval_envs: 64}

# The 3-D task (needle-gym train --env NeedleTarget3D-v0 --algo sac): the PPO entry's env, wrappers and reward
# (ppo.yml says why), with SAC's off-policy update: 32 envs, one gradient step per 4 decisions (gradient_steps 8
# per step of the 32 envs), a replay buffer of 3e5 decisions (about 3,000 episodes), gamma 0.995 as PPO's.
NeedleTarget3D-v0:
  n_envs: 32
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  env_kwargs: {obs_mode: estimate, filter: robust-ukf, estimate_curvature: true}
  env_wrapper:
    - needle_gym.rl.wrappers.repeat_and_history: {action_repeat: 10, history: 1, measurement_history: 6}
  vec_env_wrapper:
    - needle_gym.rl.wrappers.TrainingReward: {scale: 0.1}
  normalize: {norm_obs: true, norm_reward: false, clip_obs: 10.0}
  learning_rate: 3.0e-4
  buffer_size: 300000
  learning_starts: 5000
  batch_size: 256
  gamma: 0.995
  tau: 0.01
  train_freq: 1
  gradient_steps: 8
  ent_coef: auto
  policy_kwargs: {net_arch: [128, 128]}
