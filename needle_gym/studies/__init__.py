"""Monte Carlo studies: batched rollouts, metrics with confidence intervals, resumable result files.

* :mod:`~needle_gym.studies.rollout` — run controllers (and filters) over many seeds as one batch;
* :mod:`~needle_gym.studies.metrics` — estimation / tracking / effort / failure metrics with 95 % CIs;
* :mod:`~needle_gym.studies.consistency` — NEES / NIS against the chi-square 95 % bands;
* :mod:`~needle_gym.studies.store` — atomic CSV + Markdown results, resume after interruption;
* :mod:`~needle_gym.studies.executor` — where the cells run: in this process or as Ray tasks (``--ray``);
* :mod:`~needle_gym.studies.rows` — a study row as a declarative record (filter, curvature estimation, controller);
* :mod:`~needle_gym.studies.paper` and :mod:`~needle_gym.studies.closed_loop` — the two studies that
  ``needle-gym reproduce`` and ``needle-gym closed-loop`` run; :mod:`~needle_gym.studies.sweeps` — the
  curvature-mismatch sweep (``needle-gym sweep-curvature``).
"""
