"""A policy's network and normalisation as data: loading runs no code from the files.

SB3 saves a model as a ``.zip`` whose settings are cloudpickled and a ``VecNormalize`` as a pickle: loading either
runs whatever code the file's author put in it. The data format keeps what acting needs and nothing that
executes:

* ``<stem>.weights.npz`` (NumPy arrays, read with ``allow_pickle=False``): ``param/<name>`` for every tensor of
  the SB3 policy's ``state_dict``, ``obs_low``/``obs_high``/``act_low``/``act_high`` of its spaces and, if the
  observations were normalised, ``obs_mean``/``obs_var``;
* the policy's ``.json`` (:mod:`needle_gym.controllers.policy_file`) under ``"network"``: ``{"file", "policy",
  "policy_kwargs", "normalization": {"norm_obs", "clip_obs", "epsilon"} or null}``, every value JSON data
  (``activation_fn`` by name, :data:`ACTIVATIONS`).

:func:`load_network` rebuilds the policy with the algorithm's own policy class (``<Algo>.policy_aliases[policy]``,
an algorithm of :data:`ALGORITHMS`), fills in the arrays and returns a :class:`LoadedModel`, which acts as the
model did (``predict`` is the policy's, as SB3's algorithms' is); :func:`save_network` writes both from a model.
Own code: SB3 has no pickle-free format (its ``.zip`` keeps the spaces and schedules as cloudpickle).
"""

from __future__ import annotations

import json
import os
import zipfile

import numpy as np

__all__ = ["ACTIVATIONS", "ALGORITHMS", "LoadedModel", "network_path", "save_network", "load_network"]

#: activation functions of ``torch.nn`` a policy may name
ACTIVATIONS = ("ReLU", "Tanh", "ELU", "LeakyReLU", "SiLU", "GELU", "Sigmoid", "Softplus", "SELU", "Mish", "Identity")
#: the stable-baselines3 algorithms whose policies the format rebuilds
ALGORITHMS = ("SAC", "PPO", "TD3", "A2C", "DDPG")
_SUFFIX = ".weights.npz"


def network_path(stem: str) -> str:
    return stem + _SUFFIX


def _jsonable_kwargs(kwargs: dict) -> dict:
    out = {}
    for k, v in kwargs.items():
        if k == "activation_fn" and isinstance(v, type):
            if v.__name__ not in ACTIVATIONS:
                raise ValueError(f"policy_kwargs activation_fn {v!r} is not one of {ACTIVATIONS}")
            v = v.__name__
        json.dumps(v)  # TypeError for anything but data
        out[k] = v
    return out


def save_network(stem: str, model, normalization=None) -> dict:
    """Write ``<stem>.weights.npz`` from an SB3 ``model`` (and ``normalization``: an object with ``obs_rms``,
    ``norm_obs``, ``clip_obs``, ``epsilon``, or None); returns the ``"network"`` entry of the policy's JSON."""
    algo = type(model).__name__
    if algo not in ALGORITHMS:
        raise ValueError(f"the data format rebuilds the policies of {ALGORITHMS}, got a {algo}")
    policy = next((name for name, cls in type(model).policy_aliases.items() if type(model.policy) is cls), None)
    if policy is None:
        raise ValueError(f"the model's policy {type(model.policy).__name__} is not one of {algo}'s named policies")
    arrays = {f"param/{k}": v.detach().cpu().numpy() for k, v in model.policy.state_dict().items()}
    for name, space in (("obs", model.observation_space), ("act", model.action_space)):
        arrays[f"{name}_low"], arrays[f"{name}_high"] = np.asarray(space.low), np.asarray(space.high)
    norm = None
    if normalization is not None:
        norm = {"norm_obs": bool(normalization.norm_obs), "clip_obs": float(normalization.clip_obs),
                "epsilon": float(normalization.epsilon)}
        if normalization.norm_obs:
            arrays["obs_mean"] = np.asarray(normalization.obs_rms.mean, dtype=np.float64)
            arrays["obs_var"] = np.asarray(normalization.obs_rms.var, dtype=np.float64)
    path = network_path(stem)
    tmp = f"{path}.tmp{os.getpid()}.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, path)
    return {"file": os.path.basename(path), "policy": policy,
            "policy_kwargs": _jsonable_kwargs(dict(model.policy_kwargs)), "normalization": norm}


class LoadedModel:
    """A policy rebuilt from data: ``policy`` (the SB3 policy module), ``observation_space``, ``action_space`` and
    ``predict`` (the policy's, which SB3's ``model.predict`` calls)."""

    def __init__(self, policy, algo: str):
        self.policy = policy
        self.algo = algo
        self.observation_space = policy.observation_space
        self.action_space = policy.action_space

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False):
        return self.policy.predict(observation, state, episode_start, deterministic)


def load_network(stem: str, algo: str, network: dict):
    """``(model, normalization)`` from ``<stem>.weights.npz`` and the JSON's ``network`` entry: a
    :class:`LoadedModel` and ``(obs_mean, obs_var, clip_obs, epsilon)`` (means None when not normalised) or None.
    ``ValueError`` naming the file for anything it cannot take."""
    import gymnasium as gym
    import stable_baselines3 as sb3
    import torch

    path = network_path(stem)
    if algo not in ALGORITHMS:
        raise ValueError(f"{path}: algo must be one of {ALGORITHMS}, got algo={algo!r}")
    if not isinstance(network, dict) or not {"policy", "policy_kwargs"} <= set(network):
        raise ValueError(f"{stem}.json: 'network' must hold 'policy' and 'policy_kwargs', got {network!r}")
    cls = getattr(sb3, algo).policy_aliases.get(network["policy"])
    if cls is None:
        raise ValueError(f"{stem}.json: network policy {network['policy']!r} is not one of {algo}'s "
                         f"{list(getattr(sb3, algo).policy_aliases)}")
    kwargs = dict(network["policy_kwargs"])
    if "activation_fn" in kwargs:
        if kwargs["activation_fn"] not in ACTIVATIONS:
            raise ValueError(f"{stem}.json: activation_fn must be one of {ACTIVATIONS}, got "
                             f"{kwargs['activation_fn']!r}")
        kwargs["activation_fn"] = getattr(torch.nn, kwargs["activation_fn"])
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise ValueError(f"cannot read the policy's weights {path}: {err!r}") from err

    def space(name):
        low, high = arrays[f"{name}_low"], arrays[f"{name}_high"]
        return gym.spaces.Box(low=low, high=high, dtype=low.dtype)

    try:
        policy = cls(space("obs"), space("act"), lambda _: 0.0, **kwargs)
        policy.load_state_dict({k[6:]: torch.from_numpy(v) for k, v in arrays.items() if k.startswith("param/")})
    except (KeyError, RuntimeError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: the weights do not fit {algo} {network['policy']} with "
                         f"{network['policy_kwargs']}: {err}") from err
    policy.set_training_mode(False)
    norm = network.get("normalization")
    if norm is None:
        return LoadedModel(policy, algo), None
    mean = arrays.get("obs_mean") if norm.get("norm_obs") else None
    var = arrays.get("obs_var") if norm.get("norm_obs") else None
    if norm.get("norm_obs") and (mean is None or var is None):
        raise ValueError(f"{path}: the record says the observations were normalised but holds no obs_mean/obs_var")
    return LoadedModel(policy, algo), (mean, var, float(norm["clip_obs"]), float(norm["epsilon"]))
