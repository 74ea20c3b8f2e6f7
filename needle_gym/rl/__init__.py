"""Reinforcement learning on needle-gym with stable-baselines3 (training, evaluation, hyperparameters, benchmark).

* :class:`needle_gym.rl.config.TrainConfig` — the effective settings of a run, built from
  ``needle_gym/rl/hyperparams/<algo>.yml`` (rl-baselines3-zoo's format: ``rl_zoo3.train --conf-file`` reads the
  same files) and overrides, checked.
* :func:`needle_gym.rl.train.train` — train any SB3 algorithm in parts (setup, learn, save): ``VecNormalize``
  saved with the model, an ``EvalCallback`` on a separate env with fixed seeds (:mod:`needle_gym.rl.callbacks`),
  checkpoints, ``resume``, TensorBoard; the policy written through :mod:`needle_gym.controllers.policy_file`.
* :mod:`needle_gym.rl.vec_env` — action repeat and observation history as SB3 ``VecEnvWrapper`` s on any
  VecEnv.
* :mod:`needle_gym.rl.cli` — the ``train``, ``evaluate`` and ``sweep`` command lines (``train_main``,
  ``evaluate_main``, ``sweep_main``).
* :func:`needle_gym.rl.sweep.run_sweep` — seeds and hyperparameter searches on Ray Tune from a YAML sweep file
  (:mod:`needle_gym.rl.sweep_spec`), each trial reporting its evaluation tracking RMSE with a policy checkpoint,
  a leaderboard over seeds, resume (``Tuner.restore``); Ray imported only there.
* :func:`needle_gym.studies.evaluate.evaluate_controller` — closed-loop tracking RMSE of any controller (a
  trained policy through :class:`needle_gym.controllers.policy.PolicyController`, feedback linearisation, ...) over N
  seeded runs of the native vector env.
* :mod:`needle_gym.bench.sb3_vec_env` — throughput of the SB3 adapter against ``make_vec_env`` + ``DummyVecEnv``.

Importing this package does not import torch or stable-baselines3; its modules do.
"""
