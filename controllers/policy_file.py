"""The policy file format: one home for what training writes and
:class:`~needle_gym.controllers.policy.PolicyController` reads.

A saved policy is three files side by side, named from one stem::

    <stem>.zip                # the SB3 model
    <stem>.vecnormalize.pkl   # its VecNormalize statistics (observation mean/variance, clip), if normalised
    <stem>.json               # its settings (below)

The JSON (``format: "needle-gym-policy/2"``, written by :func:`write_policy`)::

    format, algo, env_id
    env_kwargs               the env settings it was trained with (obs_mode, filter, u_max, scenario, reference, ...)
    action_repeat, history, history_stride, history_reduce     the decisions and frames it acts on
    obs_names                one frame's components (needle_gym.controllers.observation)
    normalize, training_reward
    config                   the effective training settings as run (needle_gym.rl.config.TrainConfig)
    git_commit               ``git rev-parse HEAD`` of the code that trained it (read at the run's start), or null
    training                 decisions, env steps, wall time, library versions, command
    selection                (best-on-eval policies) the evaluation that selected it
    evaluation               closed-loop evaluation against FL, written by code
                             (needle_gym.rl.evaluate.evaluation_block): test seeds, n_runs, pooled and per-run
                             RMSE with 95 % intervals, terminations, FL's gains, the ratio, the evaluating commit
                             and command; or null
    training_seeds           (policies chosen among training seeds, needle_gym.rl.report.select_seed) every seed's
                             selection and test figures, the mean and spread
    provenance               (records upgraded from /1 by needle_gym.rl.records) how ``config`` was recovered,
                             what confirmed each setting, what is unknown

:func:`read_policy` also reads the older ``needle-gym-policy/1`` files (written before the effective settings
were recorded; ``needle_gym.rl.records.upgrade_record`` turns them into /2): the same top-level settings,
``history_stride`` / ``history_reduce`` only when not 1 / ``"last"``, no ``config`` or ``git_commit``. Both give
the same :class:`PolicyFile` record.

This module imports nothing of ``needle_gym`` outside ``needle_gym.controllers``; stable-baselines3 is imported only
inside :func:`write_policy`.
"""

from __future__ import annotations

import json
import os
import pickle
import subprocess
from dataclasses import dataclass, field

import numpy as np

from .history import check_history_reduce
from .observation import check_obs_mode

__all__ = ["FORMAT", "READABLE_FORMATS", "SUFFIXES", "DEFAULT_OBS_MODE", "DEFAULT_ENV_ID", "PolicyFile",
           "Normalization", "policy_paths", "read_policy", "read_normalization", "write_policy", "write_evaluation",
           "git_commit", "convert_policy", "write_json", "SHIPPED_DIR", "shipped_names", "find_policy"]

FORMAT = "needle-gym-policy/2"
READABLE_FORMATS = ("needle-gym-policy/1", FORMAT)
#: the three files of a saved policy: model, VecNormalize statistics, settings
SUFFIXES = (".zip", ".vecnormalize.pkl", ".json")
#: ``obs_mode`` of a file whose ``env_kwargs`` lack it: the env's own default (``NeedleSteering-v0`` builds
#: ``obs_mode="estimate"`` when not told otherwise), so the observations such a policy was trained on. Every
#: file training writes (both formats, all shipped policies) names its ``obs_mode``.
DEFAULT_OBS_MODE = "estimate"
#: ``env_id`` of a record that lacks it (every record before the 3-D task: the 2-D env)
DEFAULT_ENV_ID = "NeedleSteering-v0"
#: the policies that install with the package (package data, ``needle_gym/controllers/policies/``): readers find
#: them by name (:func:`find_policy`), from any folder
SHIPPED_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "policies")


def policy_paths(path: str) -> tuple[str, str, str]:
    """``(stem.zip, stem.vecnormalize.pkl, stem.json)`` for a path to any of them or to the stem."""
    stem = str(path)
    for ext in SUFFIXES:
        if stem.endswith(ext):
            stem = stem[: -len(ext)]
            break
    return tuple(stem + ext for ext in SUFFIXES)


def shipped_names() -> list[str]:
    """The names of the shipped policies (the stems in :data:`SHIPPED_DIR` that have a ``.json``), sorted."""
    if not os.path.isdir(SHIPPED_DIR):
        return []
    return sorted(f[: -len(".json")] for f in os.listdir(SHIPPED_DIR) if f.endswith(".json"))


def find_policy(path: str) -> str:
    """``path`` itself if any of its files exists; else, for a shipped policy's name (e.g.
    ``"sac_estimate_paper-table3"``, with or without a suffix), its stem in :data:`SHIPPED_DIR`; else ``ValueError``
    naming the path and the shipped names. Only readers resolve names: writers take ``path`` as given."""
    if not isinstance(path, (str, os.PathLike)):
        raise ValueError(f"path must be a file path or a shipped policy's name, got path={path!r}")
    files = policy_paths(path)
    if any(os.path.exists(p) for p in files):
        return str(path)
    stem, shipped = files[0][: -len(SUFFIXES[0])], shipped_names()
    if os.path.basename(stem) == stem and stem in shipped:
        return os.path.join(SHIPPED_DIR, stem)
    raise ValueError(f"no saved policy at path={str(path)!r} (none of {', '.join(files)} exists), "
                     f"and it is not a shipped policy's name; shipped: {', '.join(shipped)}")


@dataclass(frozen=True)
class PolicyFile:
    """What :func:`read_policy` returns: the settings a policy acts with, and the raw JSON (``meta``).

    ``obs_mode`` / ``include_cov``: the observations it acts on (``env_kwargs``' own, or
    :data:`DEFAULT_OBS_MODE` / False when the file does not say)."""

    algo: str
    env_kwargs: dict
    action_repeat: int = 1
    history: int = 1
    history_stride: int = 1
    history_reduce: str = "last"
    obs_names: tuple = ()
    format: str = FORMAT
    meta: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def obs_mode(self) -> str:
        """The observations it acts on: ``env_kwargs["obs_mode"]``, or :data:`DEFAULT_OBS_MODE` if not there."""
        return check_obs_mode(self.env_kwargs.get("obs_mode", DEFAULT_OBS_MODE))

    @property
    def env_id(self) -> str:
        """The env it was trained on (the record's ``env_id``, else :data:`DEFAULT_ENV_ID`)."""
        return str(self.meta.get("env_id", DEFAULT_ENV_ID))

    @property
    def include_cov(self) -> bool:
        """Whether its estimate observations carry the covariance's square-root diagonal (default False)."""
        return bool(self.env_kwargs.get("include_cov", False))

    @classmethod
    def from_meta(cls, meta: dict) -> PolicyFile:
        """The record of a JSON dict of either readable format (``ValueError`` for an unknown one)."""
        if not isinstance(meta, dict):
            raise ValueError(f"a policy record must be a JSON object, got {type(meta).__name__}")
        fmt = meta.get("format", "needle-gym-policy/1")
        if fmt not in READABLE_FORMATS:
            raise ValueError(f"policy format {fmt!r} is not readable here; readable: {READABLE_FORMATS}")
        env_kwargs = meta.get("env_kwargs", {})
        if not isinstance(env_kwargs, dict):
            raise ValueError(f"policy record: env_kwargs must be a mapping, got env_kwargs={env_kwargs!r}")
        u_max = env_kwargs.get("u_max", 0.5)  # a 3-D record without it: the 3-D env's default
        if isinstance(u_max, bool) or not isinstance(u_max, (int, float)) or not (0 < u_max < float("inf")):
            raise ValueError(f"policy record: env_kwargs u_max must be a finite rotation speed > 0 rad/s, got "
                             f"u_max={u_max!r}")
        counts = {name: _count(meta, name) for name in ("action_repeat", "history", "history_stride")}
        return cls(algo=str(meta.get("algo", "PPO")), env_kwargs=dict(env_kwargs), **counts,
                   history_reduce=check_history_reduce(meta.get("history_reduce", "last")),
                   obs_names=tuple(meta.get("obs_names", ())), format=fmt, meta=meta)


#: the largest count a record may hold (decisions held, frames stacked, their stride)
MAX_COUNT = 10_000


def _count(meta: dict, name: str) -> int:
    v = meta.get(name, 1)
    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_COUNT:
        raise ValueError(f"policy record: {name} must be an integer in 1..{MAX_COUNT}, got {name}={v!r}")
    return v


def read_policy(path: str) -> PolicyFile:
    """The :class:`PolicyFile` of the policy at ``path`` (its .zip, .json or stem); ``ValueError`` naming the file
    if its JSON is missing, unreadable or holds an invalid setting. ``path`` may be a shipped policy's name
    (:func:`find_policy`)."""
    _, _, meta_path = policy_paths(find_policy(path))
    if not os.path.exists(meta_path):
        raise ValueError(f"no saved policy at {path!r}: {meta_path} is missing")
    try:
        with open(meta_path) as f:
            return PolicyFile.from_meta(json.load(f))
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise ValueError(f"{meta_path}: {err}") from err


@dataclass(frozen=True)
class Normalization:
    """The saved ``VecNormalize`` statistics of a policy (:func:`read_normalization`).

    ``obs_rms``: SB3's ``RunningMeanStd`` (``mean``, ``var`` of shape ``(history * obs_dim,)``); ``norm_obs``:
    whether observations were normalised; ``clip_obs``, ``epsilon``: the transform
    ``clip((x - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)``."""

    obs_rms: object
    norm_obs: bool
    clip_obs: float
    epsilon: float


def read_normalization(path: str) -> Normalization | None:
    """The :class:`Normalization` saved beside the policy at ``path`` (its .zip, .json or stem), or None if it has
    no ``.vecnormalize.pkl`` (unpickling it imports stable-baselines3)."""
    _, norm_path, _ = policy_paths(path)
    if not os.path.exists(norm_path):
        return None
    try:
        with open(norm_path, "rb") as f:
            vn = pickle.load(f)  # noqa: S301 (runs code: only PolicyController.load(trusted=True) comes here)
    except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ImportError) as err:
        raise ValueError(f"cannot read the VecNormalize statistics {norm_path}: {err!r}") from err
    return Normalization(obs_rms=vn.obs_rms, norm_obs=bool(getattr(vn, "norm_obs", False)),
                         clip_obs=float(vn.clip_obs), epsilon=float(vn.epsilon))


def git_commit(folder: str | None = None) -> str | None:
    """``git rev-parse HEAD`` in ``folder`` (default: this package's folder), or None if there is no git or repo."""
    folder = folder or os.path.dirname(os.path.abspath(__file__))
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=folder, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout.strip() or None) if out.returncode == 0 else None


def _jsonable(v, key: str = "?"):
    """``v`` as JSON (numpy scalars and arrays converted, dicts and lists walked); ``TypeError`` naming the key of
    anything else that JSON cannot hold (a callable schedule, an object)."""
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, (np.integer, np.floating, np.bool_)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, dict):
        return {k: _jsonable(x, f"{key}.{k}") for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x, f"{key}[{i}]") for i, x in enumerate(v)]
    raise TypeError(f"policy JSON key {key!r}: a {type(v).__name__} ({v!r}) cannot be written as JSON; "
                    "allowed: None, bool, int, float, str, numpy scalars and arrays, dicts and lists of them")


def write_json(path: str, meta: dict) -> None:
    """Write a policy record ``meta`` to ``path`` as JSON, atomically (a temporary file, then a rename), with every
    value checked to be data (``TypeError`` naming the key otherwise)."""
    meta = {k: _jsonable(v, k) for k, v in meta.items()}
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(meta, f, indent=1)
    os.replace(tmp, path)


def write_policy(stem: str, model, venv, *, algo: str, env_id: str, env_kwargs: dict, action_repeat: int,
                 history: int, history_stride: int, history_reduce: str, obs_names, normalize, training_reward,
                 config: dict, training: dict, selection: dict | None = None, evaluation: dict | None = None,
                 commit: str | None = None) -> dict:
    """Write ``stem.zip`` (``model``, without replay buffer), ``stem.vecnormalize.pkl`` (if ``venv`` is a
    ``VecNormalize``), the data-only ``stem.weights.npz`` (:mod:`needle_gym.controllers.policy_data`) and ``stem.json``
    (the settings above and its ``network`` entry; ``commit``: default :func:`git_commit`); return the JSON dict.
    ``config``: the effective training settings as a plain dict."""
    from stable_baselines3.common.vec_env import VecNormalize

    from .policy_data import save_network

    os.makedirs(os.path.dirname(os.path.abspath(stem)) or ".", exist_ok=True)
    zip_path, norm_path, meta_path = policy_paths(stem)
    model.save(zip_path, exclude=["replay_buffer", "ep_info_buffer", "ep_success_buffer"])
    if isinstance(venv, VecNormalize):
        venv.save(norm_path)
    stats = Normalization(obs_rms=venv.obs_rms, norm_obs=bool(venv.norm_obs), clip_obs=float(venv.clip_obs),
                          epsilon=float(venv.epsilon)) if isinstance(venv, VecNormalize) else None
    network = save_network(meta_path[: -len(".json")], model, stats)  # the data-only copy the package loads
    meta = dict(format=FORMAT, algo=str(algo), env_id=env_id, env_kwargs=dict(env_kwargs), network=network,
                action_repeat=int(action_repeat), history=int(history), history_stride=int(history_stride),
                history_reduce=check_history_reduce(history_reduce), obs_names=list(obs_names),
                normalize=normalize, training_reward=training_reward, config=config,
                git_commit=git_commit() if commit is None else commit, training=training,
                **({"selection": selection} if selection is not None else {}), evaluation=evaluation)
    write_json(meta_path, meta)
    return meta


def convert_policy(path: str) -> dict:
    """Give the policy at ``path`` (trusted: its SB3 ``.zip`` and ``.vecnormalize.pkl`` are unpickled) its data-only
    copy: ``<stem>.weights.npz`` and the ``network`` entry of its JSON; returns the updated JSON dict."""
    import stable_baselines3 as sb3

    from .policy_data import save_network

    zip_path, _, meta_path = policy_paths(path)
    rec = read_policy(path)
    model = getattr(sb3, rec.algo).load(zip_path, device="cpu")
    network = save_network(meta_path[: -len(".json")], model, read_normalization(path))
    meta = dict(rec.meta)
    meta["network"] = network
    write_json(meta_path, meta)
    return meta


def write_evaluation(path: str, evaluation: dict, *, key: str = "evaluation") -> dict:
    """Set the ``evaluation`` block (or the block ``key``, e.g. ``training_seeds``) of the policy at ``path`` (a
    dict produced by code, e.g. ``needle_gym.rl.evaluate.evaluation_block``); return the updated JSON dict."""
    _, _, meta_path = policy_paths(path)
    with open(meta_path) as f:
        meta = json.load(f)
    PolicyFile.from_meta(meta)  # refuses an unknown format before writing
    meta[key] = evaluation
    write_json(meta_path, meta)
    return meta
