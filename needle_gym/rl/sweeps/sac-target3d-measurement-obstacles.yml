# Three training seeds of SAC on the 3-D task, measurement / obstacles, at the learning rate the search chose
# (needle_gym/rl/sweeps/sac-target3d-estimate-obstacles.yml, leaderboard: mean best selection success over its
# three seeds 0.0156; a tie keeps the YAML's 3e-4), 2e5 decisions a trial as the search's.
# Raw measurements: six 1 s means of the frames (ppo.yml).
#   needle-gym sweep needle_gym/rl/sweeps/sac-target3d-measurement-obstacles.yml --ray 127.0.0.1:6379
name: sac-target3d-measurement-obstacles
base:
  env_id: NeedleTarget3D-v0
  algo: sac
  obs: measurement
  scenario: obstacles
  history: 6
  history_stride: 10
  history_reduce: mean
  n_timesteps: 200000
  eval_freq: 40000
  hp: {learning_rate: 0.0003}
space:
  seed: {grid: [0, 1, 2]}
search: grid
metric: best_eval_success
mode: max
cpus_per_trial: 1
