"""A stable-baselines3 ``VecEnv`` backed by the native batched env: all envs, their filters and noise in one batch.

SB3 does not take a Gymnasium ``VectorEnv``; :class:`NeedleSB3VecEnv` is the bridge, and only that: one step is
one control period of every env. It follows SB3's conventions exactly like ``DummyVecEnv`` of single envs: it
resets an env as soon as its episode ends and returns the new episode's first observation, with the last one in
``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]`` set when the episode was cut by the
time limit; ``seed(s)`` seeds env i with ``s + i`` at the next ``reset()`` (the same draws as a single env reset
with seed ``s + i``); ``set_options({"start_state": ...})`` passes reset options. Rewards are the native env's
float64 (SB3's buffers store them as float32; :class:`~needle_gym.rl.vec_env.VecActionRepeat` sums them
in float64 first).

Action repeat and observation history are SB3 ``VecEnvWrapper`` s that wrap this adapter or any other VecEnv
(:mod:`needle_gym.rl.vec_env`: :class:`~needle_gym.rl.vec_env.VecActionRepeat`,
:class:`~needle_gym.rl.vec_env.VecObservationHistory`, their conventions there, including an episode that
ends inside a held action); :func:`make_sb3_vec_env` composes adapter and wrappers with the keywords
``action_repeat``, ``history``, ``history_stride`` and ``history_reduce`` (all default off, so the defaults equal
``DummyVecEnv``):

* ``action_repeat=k``: hold each action for k control periods (k * dt s; ~0.5 s, k = 10, helps learning on
  this slow plant). One ``step`` is one decision; its reward is the sum of the k periods' rewards.
* ``history=h``: the observation is the last h control-period observations stacked, oldest first
  (shape ``(h * d,)``); at an episode start all h slots hold the first observation (an episode restarted
  inside a held action then also records the periods it plays with ``a = 0`` before its first decision). With
  action repeat the history still has one slot per control period, so h = k covers exactly the frames of the
  last decision.
* ``history_stride=s`` (with ``history=h``): the h stacked frames are every s-th control period, ending at the
  current one (frames t - (h-1) s, ..., t - s, t): a window of (h - 1) s + 1 periods in h frames. Default 1.
* ``history_reduce="mean"`` (with a stride s > 1): each frame is instead the mean of its s periods' observations
  (a window of h s periods; the noise of raw measurements averaged rather than skipped); ``"geometric"``: means
  over blocks of s, 2 s, 4 s, ... periods towards the past (a window of s (2^h - 1) periods); see
  :mod:`needle_gym.controllers.history`. Default ``"last"``.

``infos[i]`` holds ``t`` (s), ``state`` (true [x, beta, gamma]), ``x_ref``, ``sq_err`` ((x - x_ref)^2 of the
period, mm^2; summed over a decision by ``VecActionRepeat``, which adds ``periods``, how many periods the sum
covers), in estimate mode ``estimate``, and with ``estimate_curvature=True`` ``curvature_estimate`` and
``curvature_estimate_sd`` (floats, 1/mm); the full batched info of the native env is in
:attr:`NeedleSB3VecEnv.last_info`.

>>> from needle_gym.rl.vec_env import make_sb3_vec_env
>>> venv = make_sb3_vec_env(4, obs_mode="state", action_repeat=10, history=2)
>>> venv.seed(0)
[0, 1, 2, 3]
>>> venv.reset().shape
(4, 12)
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from needle_gym.envs.inputs import parse_actions, parse_seed, reset_options
from needle_gym.envs.vector import NeedleSteeringVectorEnv
from needle_gym.rl.vec_env.base import check_int

__all__ = ["NeedleSB3VecEnv"]


#: attributes fixed when the batch is built: ``set_attr`` of one is a ``ValueError`` naming the constructor
_SETTINGS = ("config", "scenario", "obs_mode", "include_cov", "estimate_curvature", "reference", "render_mode",
             "u_max", "observation_names", "estimator", "num_envs", "observation_space", "action_space",
             "single_observation_space", "single_action_space", "autoreset_mode", "metadata", "spec", "env_kwargs",
             "info_keys")
#: settings of the VecEnvWrappers of :func:`make_sb3_vec_env`, not of the adapter
_WRAPPER_SETTINGS = ("action_repeat", "history", "history_stride", "history_reduce")


class NeedleSB3VecEnv(VecEnv):
    """``num_envs`` needle envs as one SB3 ``VecEnv``, one control period per step (see the module docstring).

    Arguments: ``num_envs``; ``info_keys`` (which of the native env's per-env info arrays to copy into each
    ``infos[i]`` and ``reset_infos[i]``; default ``("t", "state", "x_ref")`` plus ``"estimate"`` in estimate
    mode, plus ``"curvature_estimate", "curvature_estimate_sd"`` with ``estimate_curvature=True``); every other
    keyword goes to :class:`~needle_gym.envs.vector.NeedleSteeringVectorEnv` (``scenario``, ``obs_mode``,
    ``u_max``, ``filter``, ``reference``, ``render_mode``, ...). Action repeat and history:
    :func:`make_sb3_vec_env`.

    The VecEnv contract as ``DummyVecEnv`` of single envs keeps it (tests/rl/test_sb3_vec_contract.py):
    ``get_attr`` answers per env (``observation_space`` / ``action_space``: one env's spaces; ``env_kwargs``:
    copies of the settings); ``set_attr`` sets an attribute of the batched env for all envs at once -- one batch
    cannot hold per-env values, so a subset of indices, a setting fixed at construction (``u_max``, ``obs_mode``,
    ``env_kwargs``, ...) or a wrapper's setting (``action_repeat``, ``history*``) is a ``ValueError`` naming the
    alternative; ``env_method("reset", indices=...)`` restarts only those envs (their generators continue; a
    ``seed`` for a subset is refused: ``seed(s)`` then ``reset()``), ``env_method("render", indices=...)`` draws
    each env's own path, ``get_wrapper_attr`` / ``set_wrapper_attr`` / ``has_wrapper_attr`` act as
    ``get_attr`` / ``set_attr``; another method of the native env is called once on the batch (all indices only);
    ``reset_infos`` holds each env's reset info (after SB3's auto-reset too); ``get_images()`` one image per env and
    ``render()`` their tiling (SB3's ``VecEnv.render``, with its warning for another mode). With
    ``render_mode="rgb_array"`` the native env records each env's path since its last reset for these images.
    """

    def __init__(self, num_envs: int = 8, *, info_keys=None, **env_kwargs):
        n = check_int("num_envs", num_envs)
        for key in _WRAPPER_SETTINGS:
            if key in env_kwargs:
                raise TypeError(f"NeedleSB3VecEnv is only the batched env; {key}= is a VecEnvWrapper now: use "
                                f"make_sb3_vec_env(num_envs, {key}=...) (needle_gym.rl.vec_env)")
        if "render_envs" in env_kwargs:
            raise TypeError("NeedleSB3VecEnv draws every env (get_images(), env_method('render', indices=...)): "
                            f"leave render_envs={env_kwargs['render_envs']!r} out")
        env_kwargs.pop("autoreset_mode", None)
        self.env_kwargs = dict(env_kwargs)
        self.venv = NeedleSteeringVectorEnv(n, autoreset_mode=AutoresetMode.SAME_STEP, **env_kwargs)
        self.single_observation_space = self.venv.single_observation_space
        self.render_mode = self.venv.render_mode
        super().__init__(n, self.single_observation_space, self.venv.single_action_space)
        self.metadata = dict(self.venv.metadata)
        self.obs_mode = self.venv.obs_mode
        self.u_max = self.venv.u_max
        self.config = self.venv.config
        if info_keys is None:
            info_keys = ("t", "state", "x_ref") + (("estimate",) if self.obs_mode == "estimate" else ())
            if self.venv.estimate_curvature:
                info_keys += ("curvature_estimate", "curvature_estimate_sd")
        self.info_keys = tuple(info_keys)
        self._actions = np.zeros(n)
        self.last_info: dict = {}
        self._started = False

    # -- VecEnv API --------------------------------------------------------------------------------------------
    def reset(self):
        seeds = self._seeds
        seed = None if all(s is None for s in seeds) else seeds
        if seed is not None and any(s is None for s in seeds):
            raise ValueError(f"seed() all envs or none (a batch is seeded at once), got seeds {seeds!r}")
        if seed is not None:
            if any(int(s) != int(seeds[0]) + i for i, s in enumerate(seeds)):
                raise ValueError(f"the batch seeds env i with seed + i; got non-consecutive seeds {seeds!r}")
            seed = int(seeds[0])
        options = self._batch_options()
        obs, info = self.venv.reset(seed=seed, options=options)
        self.last_info = info
        self.reset_infos = [self._env_info(info, i) for i in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        self._started = True
        return np.array(obs, dtype=np.float32)

    def set_options(self, options: list[dict] | dict | None = None) -> None:
        """SB3's ``VecEnv.set_options`` (for the next ``reset()``), checked now: None, one dict of reset options
        for every env, or a list of ``num_envs`` of them (:func:`~needle_gym.envs.inputs.reset_options`)."""
        n = self.num_envs
        if not (options is None or isinstance(options, dict) or
                (isinstance(options, (list, tuple)) and len(options) == n)):
            raise TypeError(f"options must be None, a dict of reset options or a list of {n} of them (one per env), "
                            f"got options={options!r} (a {type(options).__name__})")
        for o in [options] if options is None or isinstance(options, dict) else options:
            reset_options(o, limits=self.config.limits)
        super().set_options(options)

    def _batch_options(self):
        opts = self._options
        if all(not o for o in opts):
            return None
        for o in opts:
            reset_options(o, limits=self.config.limits)  # each env's: known keys, a start in the safe region
        if any("start_state" not in o for o in opts):
            raise ValueError("set 'start_state' for all envs or none")
        return {"start_state": np.stack([np.asarray(o["start_state"], dtype=np.float64) for o in opts])}

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = parse_actions(actions, self.num_envs)

    def _env_info(self, info: dict, i: int) -> dict:
        return {key: _item(info[key], i) for key in self.info_keys if key in info}

    def _infos(self, info: dict, sq: np.ndarray) -> list[dict]:
        """One dict per env of this period's ``info_keys`` (copies, so later periods do not change them), with
        ``TimeLimit.truncated`` False and the period's ``sq_err``."""
        keys = [k for k in self.info_keys if k in info]
        cols = [list(np.array(info[k])) if np.ndim(info[k]) > 1 else np.asarray(info[k]).tolist() for k in keys]
        keys += ["TimeLimit.truncated", "sq_err"]
        cols += [[False] * self.num_envs, sq.tolist()]
        return [dict(zip(keys, vals)) for vals in zip(*cols)]

    def step_wait(self):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        obs, r, te, tr, info = self.venv.step(self._actions)
        self.last_info = info
        sq = (info["state"][:, 0] - info["x_ref"]) ** 2
        done = te | tr
        if not done.any():
            return np.array(obs, dtype=np.float32), np.asarray(r, dtype=np.float64), done, self._infos(info, sq)
        fi, fin = info["final_info"], info["final_obs"]
        sq = np.where(done, (fi["state"][:, 0] - fi["x_ref"]) ** 2, sq)
        infos = self._infos(info, sq)
        for i in np.flatnonzero(done).tolist():
            d = {key: _item(fi[key], i) for key in self.info_keys if key in fi}
            d["terminal_observation"] = np.array(fin[i], dtype=np.float32)
            d["TimeLimit.truncated"] = bool(tr[i] and not te[i])
            d["sq_err"] = infos[i]["sq_err"]
            infos[i] = d
            self.reset_infos[i] = self._env_info(info, i)  # SAME_STEP: info is the new episode's
        return np.array(obs, dtype=np.float32), np.asarray(r, dtype=np.float64), done, infos

    def close(self) -> None:
        self.venv.close()

    def seed(self, seed: int | None = None):
        """Seed env i with ``seed + i`` at the next ``reset()`` (returns the seeds, as SB3's ``VecEnv.seed``;
        ``seed`` None or an int >= 0, else ``ValueError``)."""
        return super().seed(parse_seed(seed))

    # -- per-env access (the contract of DummyVecEnv where one batch allows it) ---------------------------------
    def _indices(self, indices) -> list[int]:
        n = self.num_envs
        idx = list(self._get_indices(indices))
        bad = [i for i in idx if not isinstance(i, (int, np.integer)) or not -n <= i < n]
        if bad:
            raise ValueError(f"indices must be env indices in [-{n}, {n}), got {bad}")
        return [int(i) % n for i in idx]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        idx = self._indices(indices)
        if attr_name in _WRAPPER_SETTINGS:
            raise AttributeError(f"NeedleSB3VecEnv has no {attr_name!r}: it is a setting of the VecEnvWrapper "
                                 f"make_sb3_vec_env(num_envs, {attr_name}=...) adds, which answers get_attr for it")
        if attr_name == "env_kwargs":
            return [dict(self.env_kwargs) for _ in idx]
        if attr_name in ("observation_space", "action_space"):
            attr_name = "single_" + attr_name
        value = getattr(self.venv, attr_name)
        return [value for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        idx = self._indices(indices)
        n = self.num_envs
        if sorted(set(idx)) != list(range(n)):
            raise ValueError(f"set_attr({attr_name!r}, indices={list(self._get_indices(indices))}) must target all "
                             f"{n} envs: they share one batch, which holds one value (for per-env attributes use a "
                             "DummyVecEnv of single envs)")
        if attr_name in _WRAPPER_SETTINGS:
            raise ValueError(f"NeedleSB3VecEnv has no {attr_name!r}: build the chain with "
                             f"make_sb3_vec_env({n}, {attr_name}=...)")
        if attr_name in _SETTINGS:
            how = "**env_kwargs" if attr_name == "env_kwargs" else f"{attr_name}=..."
            raise ValueError(f"{attr_name} is fixed when the batch is built (the env's settings, spaces and filter "
                             f"follow from it): make a new NeedleSB3VecEnv({n}, {how})")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        idx = self._indices(indices)
        if method_name == "reset":
            return self._reset_envs(idx, *method_args, **method_kwargs)
        if method_name == "render":
            return [self._image(i) for i in idx]
        if method_name == "get_wrapper_attr":
            return self.get_attr(*method_args, indices=idx, **method_kwargs)
        if method_name == "has_wrapper_attr":
            name = method_args[0]
            return [name == "env_kwargs" or hasattr(self.venv, name) for _ in idx]
        if method_name == "set_wrapper_attr":
            method_kwargs.pop("force", None)
            self.set_attr(*method_args, indices=idx, **method_kwargs)
            return [None for _ in idx]
        if sorted(set(idx)) != list(range(self.num_envs)):
            raise ValueError(f"env_method({method_name!r}) calls the one batched env, so it needs all "
                             f"{self.num_envs} envs (indices=None); per env: 'reset', 'render', 'get_wrapper_attr', "
                             "'set_wrapper_attr', 'has_wrapper_attr'")
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in idx]

    def _reset_envs(self, idx: list[int], *, seed=None, options=None) -> list[tuple]:
        """``env_method("reset", indices=idx)``: new episodes in envs ``idx`` only; ``[(obs_i, info_i), ...]``."""
        if seed is not None:
            raise ValueError(f"env_method('reset', seed={seed!r}) on some envs: the batch is seeded at once; "
                             "call seed(s) then reset() (env i gets s + i)")
        if not self._started:
            raise RuntimeError("call reset() before env_method('reset', indices=...)")
        start, _ = reset_options(options, self.num_envs, self.config.limits)
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[idx] = True
        obs, info = self.venv.reset(options={"reset_mask": mask, "start_state": start})
        self.last_info = info
        for i in idx:
            self.reset_infos[i] = self._env_info(info, i)
        return [(np.array(obs[i], dtype=np.float32), self.reset_infos[i]) for i in idx]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    # -- images --------------------------------------------------------------------------------------------------
    def _image(self, i: int):
        """Env ``i``'s path since its last reset as an RGB array (``render_mode="rgb_array"``), else None: the
        native env's frame of it (the native env records every env's path, also across SB3's auto-resets)."""
        if self.render_mode != "rgb_array":
            return None
        if not self._started:
            raise RuntimeError("call reset() before render(): there is no episode to draw yet")
        return self.venv.frame(i)

    def get_images(self):
        if self.render_mode != "rgb_array":
            warnings.warn(f"The render mode is {self.render_mode}, but this method assumes it is `rgb_array` to "
                          "obtain images.", stacklevel=2)
            return [None] * self.num_envs
        return [self._image(i) for i in range(self.num_envs)]

    def render(self, mode: str | None = None):
        """SB3's ``VecEnv.render``: the tiled images of every env (``render_mode="rgb_array"``; another ``mode``
        warns and returns None, as for ``DummyVecEnv``)."""
        return super().render(mode=mode)


def _item(arr, i):
    v = arr[i]
    return v.copy() if isinstance(v, np.ndarray) else v.item() if hasattr(v, "item") else v


