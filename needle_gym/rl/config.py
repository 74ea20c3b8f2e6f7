"""Hyperparameters in rl-baselines3-zoo's format: ``hyperparams/<algo>.yml``, flat keys per env id, read by the
zoo (``python -m rl_zoo3.train --conf-file``) and, translated, by the project's trainer.

Layout::

    NeedleSteering-v0:            # what rl-zoo reads (every scenario: the zoo keys by env id only)
      n_envs: 8
      n_timesteps: !!float 2e5    # SB3 timesteps = decisions (one decision = action_repeat control periods)
      policy: MlpPolicy
      env_kwargs: {obs_mode: estimate, filter: asvd-ukf}
      env_wrapper:                # action repeat and history (needle_gym.rl.wrappers.repeat_and_history)
        - needle_gym.rl.wrappers.repeat_and_history: {action_repeat: 10, history: 1, measurement_history: 10}
      vec_env_wrapper:            # training reward (needle_gym.rl.wrappers.TrainingReward)
        - needle_gym.rl.wrappers.TrainingReward: {scale: 0.01, floor: -100.0}
      normalize: {norm_obs: true, norm_reward: false}
      policy_kwargs: {net_arch: [64, 64]}
      ...                         # every other key goes to the algorithm's constructor
    needle-gym-trainer:           # the project trainer's settings that are zoo command-line flags
      NeedleSteering-v0: {eval_freq: 10000, n_eval_envs: 16}

:func:`load_hyperparams` translates an entry into the trainer's flat view (``env_kwargs`` with ``action_repeat``,
``history``, ``measurement_history``, ...; ``reward``; ``normalize``; ``eval_freq``, ...), refusing a wrapper or
callback the trainer cannot apply. As in the zoo, ``policy_kwargs`` may also be a string such as
``"dict(net_arch=[64, 64])"``, and ``learning_rate`` may be ``"lin_3e-4"`` (linear decay to 0).

:class:`TrainConfig` is the merged, effective setting of one run: :meth:`TrainConfig.build` reads the YAML entry,
applies ``--hp KEY=VALUE`` overrides (keys of the trainer's view) and the command-line choices (observation,
filter, history, action repeat, ``u_max``, scenario, timesteps, ...), and validates the result;
``needle_gym.rl.train.train(config)`` runs it and the saved policy's JSON records it
(:mod:`needle_gym.controllers.policy_file`).
"""

from __future__ import annotations

import copy
import dataclasses
import os
import shlex
import sys
from dataclasses import dataclass, field

import yaml

from needle_gym.controllers.history import HISTORY_REDUCE, history_window
from needle_gym.controllers.observation import OBS_MODES
from needle_gym.rl.policy_kwargs import parse_policy_kwargs
from needle_gym.rl.zoo_format import (
    DEFAULT_SCENARIO,
    ENV_ID,
    ENV_IDS,
    ENV_WRAPPER,
    ENV_WRAPPER_KEYS,
    HYPERPARAMS_DIR,
    REWARD_WRAPPER,
    SETUP_KEYS,
    TARGET3D_ID,
    TRAINER_KEY,
    check_env_id,
    load_hyperparams,
    zoo_file_data,
)
from needle_gym.seeds import SELECTION_SEEDS, check_disjoint, training_seed

__all__ = ["HYPERPARAMS_DIR", "ENV_ID", "TARGET3D_ID", "ENV_IDS", "ENV_WRAPPER", "REWARD_WRAPPER", "TRAINER_KEY",
           "SETUP_KEYS", "TrainConfig", "load_hyperparams", "zoo_file_data", "split_hyperparams", "parse_override",
           "env_settings", "history_for", "field_default"]

def history_for(obs_mode: str, history: int | None, measurement_history: int = 10) -> int:
    """Frames of history for ``obs_mode``: ``measurement_history`` for raw measurements (no filter), else
    ``history`` (None: 1); the one rule of the trainer and of :func:`~needle_gym.rl.wrappers.repeat_and_history`."""
    h = measurement_history if obs_mode == "measurement" else (1 if history is None else history)
    if isinstance(h, bool) or not isinstance(h, int) or h < 1:
        raise ValueError(f"history must be an integer >= 1, got {h!r} for obs_mode={obs_mode!r} (history={history!r}, "
                         f"measurement_history={measurement_history!r})")
    return h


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
    zoo-style strings converted: ``policy_kwargs`` parsed as data, never evaluated
    (:func:`~needle_gym.rl.policy_kwargs.parse_policy_kwargs`), ``lin_<x>`` schedules."""
    setup = {k: copy.deepcopy(hp[k]) for k in SETUP_KEYS if k in hp}
    algo = {k: copy.deepcopy(v) for k, v in hp.items() if k not in SETUP_KEYS}
    if "policy_kwargs" in algo:  # read as data, never evaluated (needle_gym.rl.policy_kwargs)
        algo["policy_kwargs"] = parse_policy_kwargs(algo["policy_kwargs"])
    for key in ("learning_rate", "clip_range"):
        v = algo.get(key)
        if isinstance(v, str) and v.startswith("lin_"):
            algo[key] = _linear(float(v[4:]))
    if isinstance(algo.get("train_freq"), list):
        algo["train_freq"] = tuple(algo["train_freq"])
    return setup, algo


def _override(full: dict, hp: dict | None) -> None:
    """The ``hp`` overrides on the YAML entry ``full``; ``env_kwargs`` replaces the env's settings but keeps the
    entry's env_wrapper keys (action repeat, history): in the zoo's file they are apart from env_kwargs."""
    for k, v in (hp or {}).items():
        if k == "env_kwargs" and isinstance(v, dict):
            kept = {w: full["env_kwargs"][w] for w in ENV_WRAPPER_KEYS if w in (full.get("env_kwargs") or {})}
            v = {**kept, **v}
        full[k] = v


def env_settings(hp_env: dict, *, obs: str | None = None, filter: str | None = None, history: int | None = None,
                 action_repeat: int | None = None, u_max: float | None = None, scenario: str | None = None,
                 extra: dict | None = None) -> tuple[dict, int, int]:
    """``(env_kwargs, action_repeat, history)`` from the YAML's ``env_kwargs`` and explicit overrides (the YAML's
    ``measurement_history`` is the default history of raw-measurement observations)."""
    kw = dict(hp_env or {})
    k = int(kw.pop("action_repeat", 1) if action_repeat is None else action_repeat)
    kw.pop("action_repeat", None)
    h_yaml = kw.pop("history", None)
    h_meas = kw.pop("measurement_history", 10)
    if obs is not None:
        if obs not in OBS_MODES:
            raise ValueError(f"obs must be one of {OBS_MODES}, got obs={obs!r}")
        kw["obs_mode"] = obs
    kw.setdefault("obs_mode", "estimate")
    if history is None:
        history = history_for(kw["obs_mode"], h_yaml, h_meas)
    if filter is not None:
        kw["filter"] = filter
    if kw["obs_mode"] != "estimate":
        for key in ("filter", "filter_options", "include_cov", "estimate_curvature"):
            kw.pop(key, None)
    if u_max is not None:
        kw["u_max"] = float(u_max)
    if scenario is not None:
        kw["scenario"] = scenario
    kw.update(extra or {})
    return kw, k, int(history)


_NORMALIZE_KEYS = ("norm_obs", "norm_reward", "clip_obs", "clip_reward", "gamma", "epsilon", "norm_obs_keys")
_INT_FIELDS = {"action_repeat": 1, "history": 1, "history_stride": 1, "n_envs": 1, "n_timesteps": 1,
               "eval_freq": 1, "n_eval_envs": 1, "checkpoint_freq": 1, "threads": 1, "seed": 0, "eval_seed": 0,
               "verbose": 0}


@dataclass(frozen=True)
class TrainConfig:
    """The effective settings of one training run (build it with :meth:`build`; every field is checked).

    Timesteps (``n_timesteps``, ``eval_freq``, ``checkpoint_freq``) count SB3 timesteps = decisions summed over
    envs; one decision is ``action_repeat`` control periods. ``env_kwargs``: the env's settings (``obs_mode``,
    ``filter``, ``scenario``, ``u_max``, ...); ``hyperparams``: the algorithm's constructor arguments as in the
    YAML (zoo strings unconverted; :meth:`algo_kwargs` converts them); ``normalize``: ``VecNormalize`` options
    or None; ``reward``: :class:`~needle_gym.rl.wrappers.TrainingReward` options or None; ``seed``: the run seed
    (the model's; training env i starts at ``needle_gym.seeds.training_seed(seed) + i``, :attr:`train_env_seed`);
    ``eval_seed``: the evaluation env's fixed seed (its env i: ``eval_seed + i``, all inside
    ``needle_gym.seeds.SELECTION_SEEDS``, checked); ``resume``: continue from the newest checkpoint in ``out``;
    ``init_from``: a saved policy whose weights and observation statistics start a fresh run; ``env_id``: the env
    (:data:`ENV_IDS`: ``NeedleSteering-v0`` through :class:`~needle_gym.rl.vec_env.NeedleSB3VecEnv`,
    ``NeedleTarget3D-v0`` through :class:`~needle_gym.rl.vec_env.Target3DSB3VecEnv`; each its own YAML entry).
    """

    algo: str = "SAC"
    scenario: str = "paper-table3"
    env_kwargs: dict = field(default_factory=lambda: {"obs_mode": "estimate"})
    action_repeat: int = 1
    history: int = 1
    history_stride: int = 1
    history_reduce: str = "last"
    n_envs: int = 8
    n_timesteps: int = 100_000
    seed: int = 0
    policy: str = "MlpPolicy"
    hyperparams: dict = field(default_factory=dict)
    normalize: dict | None = None
    reward: dict | None = None
    eval_freq: int = 20_000
    n_eval_envs: int = 16
    eval_seed: int = SELECTION_SEEDS.start
    checkpoint_freq: int = 50_000
    out: str = ""
    resume: bool = False
    init_from: str | None = None
    threads: int = 1
    progress_bar: bool = True
    tensorboard: bool = True
    verbose: int = 0
    command: str = ""
    hyperparams_path: str | None = None
    env_id: str = ENV_ID

    def __post_init__(self):
        for name, low in _INT_FIELDS.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"TrainConfig.{name} must be an integer >= {low}, got {name}={v!r}")
        import stable_baselines3 as sb3

        if not isinstance(self.algo, str) or self.algo != self.algo.upper() or not hasattr(sb3, self.algo):
            raise ValueError(f"TrainConfig.algo must name an SB3 algorithm in capitals (PPO, SAC, TD3, A2C, DDPG, "
                             f"...), got algo={self.algo!r}")
        mode = self.env_kwargs.get("obs_mode") if isinstance(self.env_kwargs, dict) else None
        if mode not in OBS_MODES:
            raise ValueError(f"TrainConfig.env_kwargs['obs_mode'] must be one of {OBS_MODES}, got {mode!r}")
        if self.history_reduce not in HISTORY_REDUCE:
            raise ValueError(f"TrainConfig.history_reduce must be one of {HISTORY_REDUCE}, "
                             f"got history_reduce={self.history_reduce!r}")
        history_window(self.history, self.history_stride, self.history_reduce)
        for name, keys in (("normalize", _NORMALIZE_KEYS), ("reward", ("scale", "floor"))):
            v = getattr(self, name)
            if v is not None and not isinstance(v, dict):
                raise TypeError(f"TrainConfig.{name} must be a dict or None, got {name}={v!r}")
            if v and set(v) - set(keys):
                raise ValueError(f"TrainConfig.{name}: unknown keys {sorted(set(v) - set(keys))}; allowed: {keys}")
        if not isinstance(self.hyperparams, dict):
            raise TypeError(f"TrainConfig.hyperparams must be a dict, got hyperparams={self.hyperparams!r}")
        if "policy_kwargs" in self.hyperparams:  # refused now, not at training time (data only, never code)
            parse_policy_kwargs(self.hyperparams["policy_kwargs"])
        check_env_id(self.env_id)
        if not self.out:
            raise ValueError("TrainConfig.out must be a run folder, got out=''")
        last = self.eval_seed + self.n_eval_envs - 1
        if self.eval_seed not in SELECTION_SEEDS or last not in SELECTION_SEEDS:
            raise ValueError(f"TrainConfig.eval_seed: the eval env's seeds {self.eval_seed}..{last} must lie in the "
                             f"checkpoint-selection seeds {SELECTION_SEEDS.start}..{SELECTION_SEEDS.stop - 1} "
                             f"(needle_gym.seeds), got eval_seed={self.eval_seed}, n_eval_envs={self.n_eval_envs}")
        check_disjoint("TrainConfig training envs", range(self.train_env_seed, self.train_env_seed + self.n_envs))

    @property
    def train_env_seed(self) -> int:
        """The first training env's seed, ``needle_gym.seeds.training_seed(seed)`` (env i: that + i)."""
        return training_seed(self.seed)

    @property
    def obs_mode(self) -> str:
        return self.env_kwargs["obs_mode"]

    def algo_kwargs(self) -> dict:
        """The algorithm's constructor arguments (zoo strings converted, :func:`split_hyperparams`)."""
        return split_hyperparams(self.hyperparams)[1]

    def to_dict(self) -> dict:
        """Every field as a plain dict (what the policy JSON stores under ``config``)."""
        return dataclasses.asdict(self)

    def replace(self, **changes) -> TrainConfig:
        """A copy with ``changes`` (checked again)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def build(cls, algo: str = "SAC", scenario: str | None = None, *, env_id: str = ENV_ID,
              hyperparams_path: str | None = None,
              hp: dict | None = None, obs: str | None = None, filter: str | None = None, history: int | None = None,
              history_stride: int | None = None, history_reduce: str | None = None,
              action_repeat: int | None = None, u_max: float | None = None, env_extra: dict | None = None,
              **settings) -> TrainConfig:
        """The YAML entry of ``env_id`` for ``algo`` (``scenario`` None: the env's default; ``hyperparams_path``:
        another file in the same layout) with the ``hp`` overrides (YAML keys, e.g. ``{"learning_rate": 1e-3,
        "n_envs": 4}``), the env choices (None: the YAML's) and ``settings``: any other field (``seed``,
        ``n_timesteps``, ``out``, ``eval_freq``, ``n_eval_envs``, ``eval_seed``, ``checkpoint_freq``, ``resume``,
        ``init_from``, ``threads``, ``progress_bar``, ``tensorboard``, ``verbose``, ``command``; None: the YAML's or
        the default)."""
        names = {f.name for f in dataclasses.fields(cls)}
        fixed = {"algo", "scenario", "env_kwargs", "action_repeat", "history", "history_stride", "history_reduce",
                 "hyperparams", "normalize", "reward", "policy", "hyperparams_path", "env_id"}
        bad = set(settings) - (names - fixed)
        if bad:
            raise TypeError(f"TrainConfig.build got unknown settings {sorted(bad)}; allowed: "
                            f"{sorted(names - fixed)}")
        settings = {k: v for k, v in settings.items() if v is not None}
        if not isinstance(algo, str):
            raise TypeError(f"algo must be an SB3 algorithm name, got algo={algo!r}")
        algo = algo.upper()
        scenario = DEFAULT_SCENARIO[check_env_id(env_id)] if scenario is None else scenario
        full = load_hyperparams(algo.lower(), scenario, env_id=env_id, path=hyperparams_path)
        _override(full, hp)
        setup = {k: copy.deepcopy(full[k]) for k in SETUP_KEYS if k in full}
        algo_hp = {k: copy.deepcopy(v) for k, v in full.items() if k not in SETUP_KEYS}
        env_kwargs, k_rep, h = env_settings(setup.get("env_kwargs", {}), obs=obs, filter=filter, history=history,
                                            action_repeat=action_repeat, u_max=u_max, scenario=scenario,
                                            extra=env_extra)
        hs = env_kwargs.pop("history_stride", field_default("history_stride"))
        hs = hs if history_stride is None else history_stride
        hr = env_kwargs.pop("history_reduce", field_default("history_reduce"))
        hr = hr if history_reduce is None else history_reduce
        normalize = setup.get("normalize", {"norm_obs": True, "norm_reward": True})
        if isinstance(normalize, dict) and "gamma" not in normalize and "gamma" in algo_hp:
            normalize = {**normalize, "gamma": algo_hp["gamma"]}
        seed = settings.pop("seed", field_default("seed"))
        out = settings.pop("out", None) or os.path.join(
            "results", "rl" if env_id == ENV_ID else "rl3d", "runs",
            f"{algo.lower()}-{env_kwargs['obs_mode']}-{scenario}-s{seed}")
        command = settings.pop("command", None) or " ".join(shlex.quote(a) for a in sys.argv)

        def setting(name):
            """``settings``' value of ``name``, else the YAML's, else the field's default."""
            return settings.pop(name, setup.get(name, field_default(name)))

        def count(name):
            v = setting(name)
            try:
                return int(float(v))
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a number of timesteps, got {name}={v!r}") from None

        return cls(algo=algo, scenario=scenario, env_kwargs=env_kwargs, action_repeat=int(k_rep), history=int(h),
                   history_stride=int(hs), history_reduce=str(hr), n_envs=int(setting("n_envs")),
                   n_timesteps=count("n_timesteps"), seed=seed, policy=setup.get("policy", field_default("policy")),
                   hyperparams=algo_hp, normalize=normalize or None, reward=setup.get("reward") or None,
                   eval_freq=count("eval_freq"), n_eval_envs=int(setting("n_eval_envs")),
                   checkpoint_freq=count("checkpoint_freq"), out=out, command=command,
                   hyperparams_path=hyperparams_path, env_id=env_id, **settings)


def field_default(name: str):
    """The default of the :class:`TrainConfig` field ``name`` (``KeyError`` for a field without a plain default)."""
    return _FIELD_DEFAULTS[name]


_FIELD_DEFAULTS = {f.name: f.default for f in dataclasses.fields(TrainConfig) if f.default is not dataclasses.MISSING}
