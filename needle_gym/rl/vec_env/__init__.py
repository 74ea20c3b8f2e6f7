"""stable-baselines3 ``VecEnv`` s on the native batched env, one class per file as SB3's own ``common/vec_env``.

* :class:`~needle_gym.rl.vec_env.needle_vec_env.NeedleSB3VecEnv` — all envs, their filters and noise in one
  batch, one control period per step (its conventions: that module);
* :class:`~needle_gym.rl.vec_env.vec_action_repeat.VecActionRepeat` and
  :class:`~needle_gym.rl.vec_env.vec_observation_history.VecObservationHistory` — ``VecEnvWrapper`` s usable on
  any ``VecEnv``; stack them with the history inside the repeat, so that every control period enters it::

      venv = VecActionRepeat(VecObservationHistory(NeedleSB3VecEnv(16), 3, stride=4), 10)

  In an rl-baselines3-zoo hyperparameter file the same chain is ``vec_env_wrapper:
  [{needle_gym.rl.vec_env.VecObservationHistory: {history: 3, stride: 4}},
  {needle_gym.rl.vec_env.VecActionRepeat: {action_repeat: 10}}]``, applied in that order;
* :func:`~needle_gym.rl.vec_env.make.make_sb3_vec_env` — exactly that chain from keywords;
* :class:`~needle_gym.rl.vec_env.target3d_vec_env.Target3DSB3VecEnv` — the 3-D task (``NeedleTarget3D-v0``) in
  one batch.

The single-env twins (Gymnasium wrappers): :mod:`needle_gym.rl.env_wrappers`.
"""

from needle_gym.rl.vec_env.make import make_sb3_vec_env
from needle_gym.rl.vec_env.needle_vec_env import NeedleSB3VecEnv
from needle_gym.rl.vec_env.target3d_vec_env import Target3DSB3VecEnv
from needle_gym.rl.vec_env.vec_action_repeat import VecActionRepeat
from needle_gym.rl.vec_env.vec_observation_history import VecObservationHistory

__all__ = ["NeedleSB3VecEnv", "Target3DSB3VecEnv", "VecActionRepeat", "VecObservationHistory", "make_sb3_vec_env"]
