# The search for SAC on the 3-D task (issue 28): two learning rates, each with three training seeds, on the
# obstacle scenario with the filter's estimate (sac.yml's NeedleTarget3D-v0 entry), 2e5 decisions a trial. Each
# trial reports its success rate on the selection seeds (64 episodes from 100000, needle_gym.seeds) every 4e4
# decisions; the leaderboard ranks the learning rates by the mean over the seeds of each trial's best. The
# winner's learning rate is the one the other 3-D SAC settings train with (sac-target3d-seeds-*.yml).
#   needle-gym sweep needle_gym/rl/sweeps/sac-target3d-estimate-obstacles.yml --ray 127.0.0.1:6379
name: sac-target3d-estimate-obstacles
base:
  env_id: NeedleTarget3D-v0
  algo: sac
  obs: estimate
  scenario: obstacles
  n_timesteps: 200000
  eval_freq: 40000
space:
  learning_rate: {grid: [3.0e-4, 1.0e-3]}
  seed: {grid: [0, 1, 2]}
search: grid
metric: best_eval_success
mode: max
max_concurrent: 0
cpus_per_trial: 1
