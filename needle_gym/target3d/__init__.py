"""The 3-D steering task, ``NeedleTarget3D-v0``: a target at depth, obstacles, duty-cycled rotation.

* :mod:`~needle_gym.target3d.scenarios` — the catalogue, every value marked paper or assumed;
* :mod:`~needle_gym.target3d.task` — draws, target and obstacles, one control period (eq. 6 with duty cycling),
  its score;
* :mod:`~needle_gym.target3d.sensor` — the transverse ultrasound frame (the 2-D sensor on each lateral axis);
* :mod:`~needle_gym.target3d.estimation` — the filters of :mod:`needle_gym.filters` on the full pose;
* :mod:`~needle_gym.target3d.vector` / :mod:`~needle_gym.target3d.single` — the native vector env and the env.

The controllers for it (knowing nothing of filters): :mod:`needle_gym.controllers.aim_and_spin`.
"""
