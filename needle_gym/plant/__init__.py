"""The needle plant: what the world does, knowing nothing of envs, filters or policies.

* :mod:`~needle_gym.plant.kinematics` — the bevel-tip needle's kinematics (section 2 of the paper), RK4, and the
  feedback-linearising coordinates;
* :mod:`~needle_gym.plant.curvature` — curvature models: how the true curvature ``k'`` deviates from nominal;
* :mod:`~needle_gym.plant.ultrasound` — the ultrasound sensor: the measurement model, its noise and its draws;
* :mod:`~needle_gym.plant.scenarios` — named scenarios: every value of the plant's uncertainty;
* :mod:`~needle_gym.plant.draws` and :mod:`~needle_gym.plant.lean_draws` — the random draws, in a fixed order;
* :mod:`~needle_gym.plant.step` — the batched plant step, the episode start and the reward;
* :mod:`~needle_gym.plant.checks` — checks of numeric settings and start states;
* :mod:`~needle_gym.plant.backend` — two array namespaces (NumPy, Python floats) for one set of formulas.
"""
