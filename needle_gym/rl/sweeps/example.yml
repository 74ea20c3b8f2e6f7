# A sweep for `needle-gym sweep` (needle_gym/rl/sweep_spec.py documents every key): three seeds of each of four
# learning rates of the SAC estimate policy, drawn at random; each trial reports its evaluation tracking RMSE (mm,
# on the selection seeds of needle_gym.seeds) at every evaluation; the leaderboard gives the mean and spread over
# the seeds of each learning rate.
name: sac-estimate-lr
base:
  algo: sac
  obs: estimate
  filter: asvd-ukf
  scenario: paper-table3
  n_timesteps: 100000      # SB3 timesteps = decisions over all envs (the YAML's 2e5 for a full run)
  eval_freq: 10000
space:
  learning_rate: {loguniform: [1.0e-4, 1.0e-3]}
  seed: {grid: [0, 1, 2]}  # every sampled learning rate is trained with each run seed
search: random             # random | grid | optuna
num_samples: 4             # learning rates drawn (x 3 seeds = 12 trials)
metric: eval_rmse
mode: min
search_seed: 0
max_concurrent: 0          # 0: as many trials at once as the CPUs allow
cpus_per_trial: 1
