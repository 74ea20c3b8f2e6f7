"""The needle side of estimation: the model the generic filters (:mod:`needle_gym.filters`) are given, and the
filter running inside an env.

* :mod:`~needle_gym.estimation.model` — the reduced needle model as batched callables ``fx``, ``hx`` and the
  paper's filter setup;
* :mod:`~needle_gym.estimation.compiled_model` — the same model as numba code, for the filters' compiled kernel;
* :mod:`~needle_gym.estimation.estimator` — :class:`~needle_gym.estimation.estimator.EnvEstimator`, the env's
  batched filter (``obs_mode="estimate"``);
* :mod:`~needle_gym.estimation.curvature_bank` — a bank of filters over a curvature grid (a yardstick).
"""
