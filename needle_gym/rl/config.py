"""Hyperparameters in the rl-baselines3-zoo layout: ``hyperparams/<algo>.yml`` keyed by env id, then scenario.

Layout::

    NeedleSteering-v0:
      default:            # any scenario
        n_envs: 16
        n_timesteps: 2.0e5    # SB3 timesteps = decisions (one decision = action_repeat control periods)
        policy: MlpPolicy
        env_kwargs: {obs_mode: estimate, filter: asvd-ukf, action_repeat: 10, history: 1}
        normalize: {norm_obs: true, norm_reward: false}
        reward: {scale: 0.01, floor: -100}   # training reward (needle_gym.rl.wrappers.TrainingReward)
        policy_kwargs: {net_arch: [64, 64]}
        ...                   # every other key goes to the algorithm's constructor
      paper-table3:       # merged over default (dicts merged key by key)
        ...

As in the zoo, ``policy_kwargs`` may also be a string such as ``"dict(net_arch=[64, 64])"``, and
``learning_rate`` may be ``"lin_3e-4"`` (linear decay to 0).
"""

from __future__ import annotations

import copy
import os

import yaml

__all__ = ["HYPERPARAMS_DIR", "ENV_ID", "load_hyperparams", "split_hyperparams", "parse_override"]

HYPERPARAMS_DIR = os.path.join(os.path.dirname(__file__), "hyperparams")
ENV_ID = "NeedleSteering-v0"
#: keys of a YAML entry that are not arguments of the algorithm's constructor
SETUP_KEYS = ("n_envs", "n_timesteps", "policy", "env_kwargs", "normalize", "reward", "eval_freq", "n_eval_envs")


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


def load_hyperparams(algo: str, scenario: str = "paper-table3", env_id: str = ENV_ID, path: str | None = None) -> dict:
    """The merged entry ``default`` + ``scenario`` of ``env_id`` in ``<algo>.yml`` (or the file at ``path``)."""
    path = path or os.path.join(HYPERPARAMS_DIR, f"{algo.lower()}.yml")
    if not os.path.exists(path):
        raise ValueError(f"no hyperparameter file for algo={algo!r}: {path} does not exist")
    with open(path) as f:
        data = yaml.safe_load(f) or {}
    if env_id not in data:
        raise ValueError(f"{path} has no entry for env id {env_id!r} (has {sorted(data)})")
    entry = data[env_id]
    return _merge(entry.get("default", {}), entry.get(scenario, {}))


def parse_override(item: str) -> tuple[str, object]:
    """``"KEY=VALUE"`` (a ``--hp`` argument) as ``(key, value)``, the value read as YAML; a number YAML 1.1 reads
    as a string (``1e-4``: no dot) is a float."""
    if "=" not in item or not item.split("=", 1)[0].strip():
        raise ValueError(f"--hp expects KEY=VALUE, got {item!r}")
    key, text = item.split("=", 1)
    if not text.strip():
        raise ValueError(f"--hp {key.strip()}: empty value (KEY=VALUE, VALUE a YAML value), got {item!r}")
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ValueError(f"--hp {key.strip()}: {text!r} is not a YAML value ({e.__class__.__name__})") from None
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            pass
    return key.strip(), value


def _linear(initial: float):
    def schedule(progress_remaining: float) -> float:
        return progress_remaining * initial

    return schedule


def split_hyperparams(hp: dict) -> tuple[dict, dict]:
    """``(setup, algo_kwargs)``: the setup keys (:data:`SETUP_KEYS`) and the constructor arguments, with
    zoo-style strings (``policy_kwargs`` as a Python expression, ``lin_<x>`` schedules) converted."""
    setup = {k: copy.deepcopy(hp[k]) for k in SETUP_KEYS if k in hp}
    algo = {k: copy.deepcopy(v) for k, v in hp.items() if k not in SETUP_KEYS}
    pk = algo.get("policy_kwargs")
    if isinstance(pk, str):
        import torch  # noqa: F401  (zoo strings may name torch.nn activations)

        algo["policy_kwargs"] = eval(pk, {"dict": dict, "nn": torch.nn, "torch": torch})  # noqa: S307 (zoo convention)
    elif isinstance(pk, dict) and isinstance(pk.get("activation_fn"), str):
        import torch

        algo["policy_kwargs"]["activation_fn"] = getattr(torch.nn, pk["activation_fn"])
    for key in ("learning_rate", "clip_range"):
        v = algo.get(key)
        if isinstance(v, str) and v.startswith("lin_"):
            algo[key] = _linear(float(v[4:]))
    if isinstance(algo.get("train_freq"), list):
        algo["train_freq"] = tuple(algo["train_freq"])
    return setup, algo
