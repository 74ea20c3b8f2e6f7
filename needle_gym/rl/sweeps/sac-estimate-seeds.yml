# Three training seeds of the SAC estimate policy with the committed settings (rl/hyperparams/sac.yml) at the
# README's 120k decisions (1.2 M env steps): the leaderboard's mean and spread over the seeds of the best
# checkpoint's evaluation tracking RMSE (16 fixed episodes on the selection seeds) is the README's seed spread.
#   needle-gym sweep needle_gym/rl/sweeps/sac-estimate-seeds.yml
name: sac-estimate-seeds
base:
  algo: sac
  obs: estimate
  filter: asvd-ukf
  scenario: paper-table3
  n_timesteps: 120000
space:
  seed: {grid: [0, 1, 2]}
search: grid
metric: eval_rmse
mode: min
