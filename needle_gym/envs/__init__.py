"""The Gymnasium environments on the plant: ``NeedleSteering-v0`` as one env and as a native vector env.

* :mod:`~needle_gym.envs.single` — :class:`~needle_gym.envs.single.NeedleSteeringEnv`;
* :mod:`~needle_gym.envs.vector` — :class:`~needle_gym.envs.vector.NeedleSteeringVectorEnv` (``gym.make_vec``);
* :mod:`~needle_gym.envs.settings` — the keywords both share, their defaults and checks;
* :mod:`~needle_gym.envs.inputs` — actions, reset seeds and options, as the envs accept them;
* :mod:`~needle_gym.envs.spaces` — the observation modes as Gymnasium spaces;
* :mod:`~needle_gym.envs.spec` — what an env's ``EnvSpec`` records;
* :mod:`~needle_gym.envs.render` — the needle path as an RGB image.

The stable-baselines3 ``VecEnv`` on the same batch: :mod:`needle_gym.rl.vec_env`.
"""
