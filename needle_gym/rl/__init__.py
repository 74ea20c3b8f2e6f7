"""Reinforcement learning on needle-gym with stable-baselines3 (training, evaluation, hyperparameters, benchmark).

* :func:`needle_gym.rl.train.train` — train any SB3 algorithm with the zoo-style YAML of
  ``needle_gym/rl/hyperparams/<algo>.yml`` (keyed by env id, then scenario), ``VecNormalize`` saved with the
  model, ``EvalCallback`` on a separate env with fixed seeds, checkpoints, ``resume``, TensorBoard.
* :func:`needle_gym.rl.evaluate.evaluate_controller` — closed-loop tracking RMSE of any controller (a
  trained policy through :class:`controllers.policy.PolicyController`, feedback linearisation, ...) over N
  seeded runs of the native vector env.
* :mod:`needle_gym.rl.bench` — throughput of the SB3 adapter against ``make_vec_env`` + ``DummyVecEnv``.

Importing this package does not import torch or stable-baselines3; its modules do.
"""
