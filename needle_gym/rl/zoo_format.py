"""The hyperparameter files in rl-baselines3-zoo's format (``hyperparams/<algo>.yml``, flat keys per env id):
reading an entry into the trainer's flat view (:func:`load_hyperparams`) and writing one back (:func:`zoo_file_data`).
The layout: :mod:`needle_gym.rl.config`. The env ids with an entry: :data:`ENV_IDS`."""

from __future__ import annotations

import copy
import os

import yaml

__all__ = ["HYPERPARAMS_DIR", "ENV_ID", "TARGET3D_ID", "ENV_IDS", "SETUP_KEYS", "TRAINER_KEY", "ENV_WRAPPER",
           "ENV_WRAPPER_KEYS", "REWARD_WRAPPER", "DEFAULT_SCENARIO", "load_hyperparams", "zoo_file_data",
           "check_env_id"]

HYPERPARAMS_DIR = os.path.join(os.path.dirname(__file__), "hyperparams")
ENV_ID = "NeedleSteering-v0"
TARGET3D_ID = "NeedleTarget3D-v0"
#: the env ids the trainer builds (each with its entry in the hyperparameter files)
ENV_IDS = (ENV_ID, TARGET3D_ID)
#: each env id's default scenario (``needle-gym train`` without ``--scenario``)
DEFAULT_SCENARIO = {ENV_ID: "paper-table3", TARGET3D_ID: "obstacles"}
#: keys of a YAML entry that are not arguments of the algorithm's constructor
SETUP_KEYS = ("n_envs", "n_timesteps", "policy", "env_kwargs", "normalize", "reward", "eval_freq", "n_eval_envs",
              "checkpoint_freq")
#: top-level key of the trainer's own settings in a hyperparameter file (rl-zoo reads only the env id's entry)
TRAINER_KEY = "needle-gym-trainer"
#: the zoo ``env_wrapper`` and ``vec_env_wrapper`` the trainer applies itself (on the batched adapter)
ENV_WRAPPER = "needle_gym.rl.wrappers.repeat_and_history"
REWARD_WRAPPER = "needle_gym.rl.wrappers.TrainingReward"
#: the keys of the zoo entry's env_wrapper, kept in the trainer's env_kwargs
ENV_WRAPPER_KEYS = ("action_repeat", "history", "measurement_history", "history_stride", "history_reduce")


def check_env_id(env_id: str) -> str:
    """``env_id`` if the trainer builds it (:data:`ENV_IDS`), else ``ValueError`` naming the allowed ids."""
    if env_id not in ENV_IDS:
        raise ValueError(f"env_id must be one of {ENV_IDS}, got env_id={env_id!r}")
    return env_id


def _entries(path: str, key: str, value) -> list[tuple[str, dict]]:
    """A zoo wrapper / callback value (a name, ``{name: kwargs}``, or a list of them) as ``[(name, kwargs)]``."""
    out = []
    for item in value if isinstance(value, list) else [] if value is None else [value]:
        if isinstance(item, str):
            out.append((item, {}))
        elif isinstance(item, dict) and len(item) == 1 and isinstance(next(iter(item.values())) or {}, dict):
            name, kw = next(iter(item.items()))
            out.append((name, dict(kw or {})))
        else:
            raise ValueError(f"{path}: {key} entries must be a class name or {{name: {{kwargs}}}}, got {item!r}")
    return out


def zoo_file_data(flat: dict, env_id: str = ENV_ID) -> dict:
    """The inverse of :func:`load_hyperparams`: a hyperparameter file's content (rl-zoo's format) whose entry for
    ``env_id`` loads back as ``flat`` (the trainer's flat view, e.g. what an old policy record kept)."""
    hp = copy.deepcopy(flat)
    env_kwargs = dict(hp.pop("env_kwargs", None) or {})
    wrap = {k: env_kwargs.pop(k) for k in ENV_WRAPPER_KEYS if k in env_kwargs}
    hp["env_kwargs"] = env_kwargs
    if wrap:
        hp["env_wrapper"] = [{ENV_WRAPPER: wrap}]
    if hp.get("reward"):
        hp["vec_env_wrapper"] = [{REWARD_WRAPPER: hp.pop("reward")}]
    hp.pop("reward", None)
    return {env_id: hp}


def load_hyperparams(algo: str, scenario: str = "paper-table3", env_id: str = ENV_ID, path: str | None = None) -> dict:
    """The entry of ``env_id`` in ``<algo>.yml`` (or the file at ``path``), in the trainer's flat view.

    The zoo entry's ``env_wrapper`` :data:`ENV_WRAPPER` becomes ``env_kwargs`` keys (``action_repeat``,
    ``history``, ``measurement_history``, ``history_stride``, ``history_reduce``), its ``vec_env_wrapper``
    :data:`REWARD_WRAPPER` the ``reward`` options; the :data:`TRAINER_KEY` section's entry of ``env_id`` is
    merged over it. Any other wrapper, a ``callback`` or ``frame_stack``: ``ValueError`` (the trainer would
    silently not apply it). Every scenario reads the same entry (rl-zoo keys by env id only; ``scenario`` is
    accepted for the callers' sake and selects nothing: :meth:`TrainConfig.build` puts it into ``env_kwargs``).
    """
    path = path or os.path.join(HYPERPARAMS_DIR, f"{algo.lower()}.yml")
    if not os.path.exists(path):
        raise ValueError(f"no hyperparameter file for algo={algo!r}: {path} does not exist")
    with open(path) as f:
        data = yaml.safe_load(f) or {}
    if env_id not in data:
        raise ValueError(f"{path} has no entry for env id {env_id!r} (has {sorted(data)})")
    hp = copy.deepcopy(data[env_id])
    if not isinstance(hp, dict) or any(isinstance(hp.get(k), dict) for k in ("default", scenario)):
        raise ValueError(f"{path}: the entry of {env_id!r} must hold flat keys (rl-zoo's format; scenarios are env "
                         f"keywords), got keys {sorted(hp) if isinstance(hp, dict) else hp!r}")
    env_kwargs = dict(hp.get("env_kwargs") or {})
    for name, kw in _entries(path, "env_wrapper", hp.pop("env_wrapper", None)):
        if name != ENV_WRAPPER or set(kw) - set(ENV_WRAPPER_KEYS):
            raise ValueError(f"{path}: env_wrapper {name!r} {kw}: the project's trainer applies only {ENV_WRAPPER} "
                             f"with keys {ENV_WRAPPER_KEYS}")
        env_kwargs.update(kw)
    hp["env_kwargs"] = env_kwargs
    for name, kw in _entries(path, "vec_env_wrapper", hp.pop("vec_env_wrapper", None)):
        if name != REWARD_WRAPPER:
            raise ValueError(f"{path}: vec_env_wrapper {name!r}: the project's trainer applies only {REWARD_WRAPPER}")
        hp["reward"] = kw
    for key in ("callback", "frame_stack", "monitor_kwargs"):
        if key in hp:
            raise ValueError(f"{path}: {key}={hp[key]!r} is an rl-zoo key the project's trainer does not apply; "
                             "remove it or train with rl_zoo3.train")
    trainer = (data.get(TRAINER_KEY) or {}).get(env_id) or {}
    bad = set(trainer) - set(SETUP_KEYS)
    if bad:
        raise ValueError(f"{path}: {TRAINER_KEY}.{env_id} has unknown keys {sorted(bad)}; allowed: {SETUP_KEYS}")
    hp.update(copy.deepcopy(trainer))
    return hp
