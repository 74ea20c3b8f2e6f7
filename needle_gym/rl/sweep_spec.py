"""The sweep file: a YAML of what :mod:`needle_gym.rl.sweep` trains, read and checked here (no Ray needed).

Layout (``needle_gym/rl/sweeps/example.yml`` is a complete one)::

    name: sac-estimate-lr          # the sweep's folder under --out (default: the file's stem)
    base:                          # every trial's settings: needle_gym.rl.config.TrainConfig.build's arguments
      algo: sac
      obs: estimate
      scenario: paper-table3
      n_timesteps: 20000
      hp: {n_envs: 4}              # hyperparameter overrides (YAML keys of rl/hyperparams/<algo>.yml)
      env_kwargs: {max_time: 50}   # extra env settings
    space:                         # what varies: a build argument, a setting or a hyperparameter, one domain each
      learning_rate: {loguniform: [1.0e-4, 1.0e-3]}
      seed: {grid: [0, 1, 2]}      # the trainer's run seed (its own seed ranges: needle_gym.seeds)
    search: random                 # random | grid | optuna
    num_samples: 4                 # hyperparameter configurations (random, optuna); grid: every combination once
    metric: eval_rmse              # eval_rmse | best_eval_rmse | mean_reward
    mode: min                      # min | max
    search_seed: 0                 # the searcher's random state
    max_concurrent: 0              # trials at once (0: as many as the CPUs allow)
    cpus_per_trial: 1

Domains: ``uniform: [lo, hi]``, ``loguniform: [lo, hi]`` (lo > 0), ``randint: [lo, hi]`` (hi excluded, as
``tune.randint``), ``choice: [a, b, ...]``, ``grid: [a, b, ...]``. ``search: grid`` needs every domain to be a
grid. ``seed: {grid: [...]}`` is special: under random and optuna search each sampled configuration is trained
once per seed (Tune's ``Repeater``; Optuna sees the mean over the seeds), so the leaderboard's spread over seeds
is over the same hyperparameters; any other grid needs ``search: grid``. A bad key or value raises ``ValueError``
naming it (``space.learning_rate.loguniform: ...``).
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import os
from dataclasses import dataclass, field

import yaml

__all__ = ["SweepSpec", "load_sweep", "DOMAINS", "SEARCHES", "METRICS", "BUILD_ARGS", "SETTINGS", "EXAMPLE"]

EXAMPLE = os.path.join(os.path.dirname(__file__), "sweeps", "example.yml")
DOMAINS = ("uniform", "loguniform", "randint", "choice", "grid")
SEARCHES = ("random", "grid", "optuna")
#: what a trial reports at every evaluation (needle_gym.rl.sweep): this evaluation's tracking RMSE (mm), the
#: lowest so far, and SB3's mean episode reward (the 3-D task: its success rate and the best so far)
METRICS = {"eval_rmse": "min", "best_eval_rmse": "min", "mean_reward": "max", "eval_success": "max",
           "best_eval_success": "max"}
#: the metrics of each env (the 3-D task's trials report its success rate on the selection seeds)
ENV_METRICS = {"NeedleSteering-v0": ("eval_rmse", "best_eval_rmse", "mean_reward"),
               "NeedleTarget3D-v0": ("eval_success", "best_eval_success", "mean_reward")}
#: TrainConfig.build's keyword arguments a sweep may set (``hp`` and ``env_kwargs`` are dicts of their own)
BUILD_ARGS = ("env_id", "obs", "filter", "history", "history_stride", "history_reduce", "action_repeat", "u_max",
              "hyperparams_path")
#: TrainConfig fields a sweep may set (``out``, ``resume``, ``command``, ``progress_bar`` belong to the sweep)
SETTINGS = ("seed", "n_timesteps", "n_envs", "eval_freq", "n_eval_envs", "eval_seed", "checkpoint_freq", "threads",
            "tensorboard", "verbose", "init_from")
_TOP = ("name", "base", "space", "search", "num_samples", "metric", "mode", "search_seed", "max_concurrent",
        "cpus_per_trial")


def _fail(where: str, value, allowed: str):
    raise ValueError(f"{where}: {allowed}, got {value!r}")


def _check_domain(key: str, dom) -> None:
    where = f"space.{key}"
    if not isinstance(dom, dict) or len(dom) != 1 or next(iter(dom)) not in DOMAINS:
        _fail(where, dom, f"expected a mapping with one key of {DOMAINS} (e.g. {{loguniform: [1.0e-4, 1.0e-3]}}; "
                          "fixed values go under base)")
    kind, args = next(iter(dom.items()))
    where = f"{where}.{kind}"
    if not isinstance(args, list) or not args:
        _fail(where, args, "expected a non-empty list")
    if kind in ("choice", "grid"):
        return
    if len(args) != 2 or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in args):
        _fail(where, args, "expected [low, high], two numbers")
    lo, hi = args
    if not lo < hi:
        _fail(where, args, "expected low < high")
    if kind == "loguniform" and lo <= 0:
        _fail(where, args, "expected 0 < low < high")
    if kind == "randint" and not all(isinstance(a, int) for a in args):
        _fail(where, args, "expected two integers")


@dataclass(frozen=True)
class SweepSpec:
    """A checked sweep file (see the module docstring); build it with :func:`load_sweep`."""

    name: str
    base: dict
    space: dict
    search: str = "random"
    num_samples: int = 1
    metric: str = "eval_rmse"
    mode: str = "min"
    search_seed: int = 0
    max_concurrent: int = 0
    cpus_per_trial: float = 1.0
    seeds: tuple = field(init=False)

    def __post_init__(self):
        seed_dom = self.space.get("seed", {})
        object.__setattr__(self, "seeds", tuple(seed_dom["grid"]) if "grid" in seed_dom else ())

    @property
    def repeat(self) -> int:
        """Trials per sampled configuration: the seeds of ``seed: {grid: ...}`` under random / optuna search."""
        return len(self.seeds) if self.search != "grid" and self.seeds else 1

    def sampled_space(self) -> dict:
        """The domains the searcher draws (under random / optuna search without the repeated seed grid)."""
        return {k: v for k, v in self.space.items() if not (k == "seed" and self.repeat > 1)}

    def to_dict(self) -> dict:
        return {f.name: copy.deepcopy(getattr(self, f.name)) for f in dataclasses.fields(self) if f.init}

    def train_config(self, params: dict, *, out: str, command: str = "needle-gym sweep"):
        """The :class:`~needle_gym.rl.config.TrainConfig` of one trial: ``base`` with the sampled ``params``
        (keys of ``space``) written in, run in the folder ``out``."""
        from needle_gym.rl.config import TrainConfig

        b = copy.deepcopy(self.base)
        hp, env_extra = b.pop("hp", None) or {}, b.pop("env_kwargs", None) or {}
        algo, scenario = b.pop("algo", "sac"), b.pop("scenario", None)  # None: the env's default
        for key, value in params.items():
            if key in BUILD_ARGS or key in SETTINGS:
                b[key] = value
            else:
                hp[key] = value
        b.setdefault("tensorboard", False)
        return TrainConfig.build(algo, scenario, hp=hp, env_extra=env_extra, out=out, command=command,
                                 progress_bar=False, **b)


def _algo_keys(algo: str) -> set:
    """Hyperparameter keys an algorithm takes: its constructor's arguments and the YAML's setup keys."""
    import stable_baselines3 as sb3

    from needle_gym.rl.config import SETUP_KEYS

    cls = getattr(sb3, str(algo).upper(), None)
    if cls is None:
        _fail("base.algo", algo, "expected an SB3 algorithm (sac, ppo, td3, a2c, ddpg, ...)")
    return (set(inspect.signature(cls.__init__).parameters) - {"self", "env", "policy", "seed", "verbose",
                                                                 "device", "tensorboard_log", "_init_setup_model"}
            | set(SETUP_KEYS))


def load_sweep(source) -> SweepSpec:
    """Read and check a sweep: ``source`` is a path to its YAML or the parsed dict (a dict's name defaults to
    ``"sweep"``). Every base setting is checked by building the base trial's ``TrainConfig``."""
    data, default_name = _read_sweep(source)
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name or os.sep in name or name.startswith("."):
        _fail("name", name, "expected a folder name (no '/')")
    base, space = data.get("base") or {}, data.get("space") or {}
    search = data.get("search", "random")
    _check_base_and_space(base, space, search)
    metric = data.get("metric", "eval_rmse")
    if metric not in METRICS:
        _fail("metric", metric, f"expected one of {tuple(METRICS)}")
    mode = data.get("mode", METRICS[metric])
    if mode not in ("min", "max"):
        _fail("mode", mode, "expected min or max")
    ints = {"num_samples": 1, "search_seed": 0, "max_concurrent": 0}
    vals = {}
    for key, low in ints.items():
        v = data.get(key, {"num_samples": 1, "search_seed": 0, "max_concurrent": 0}[key])
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            _fail(key, v, f"expected an integer >= {low}")
        vals[key] = v
    if search == "grid" and vals["num_samples"] != 1:
        _fail("num_samples", vals["num_samples"], "search: grid runs every combination once; expected 1")
    cpus = data.get("cpus_per_trial", 1)
    if isinstance(cpus, bool) or not isinstance(cpus, (int, float)) or not cpus > 0:
        _fail("cpus_per_trial", cpus, "expected a number > 0")
    spec = SweepSpec(name=name, base=base, space=space, search=search, metric=metric, mode=mode,
                     cpus_per_trial=float(cpus), **vals)
    try:
        first = {k: (d[next(iter(d))][0]) for k, d in space.items()}
        cfg = spec.train_config(first, out=os.path.join("results", "rl", "sweeps", name))
    except (TypeError, ValueError) as e:
        raise ValueError(f"base (with the first value of each space domain): {e}") from None
    if metric not in ENV_METRICS[cfg.env_id]:
        _fail("metric", metric, f"{cfg.env_id}'s trials report {ENV_METRICS[cfg.env_id]}")
    if cfg.eval_freq > cfg.n_timesteps:
        _fail("base.eval_freq", cfg.eval_freq, f"a trial reports at each evaluation; expected <= n_timesteps "
                                               f"({cfg.n_timesteps})")
    return spec


def _read_sweep(source) -> tuple[dict, str]:
    """``(the sweep's mapping, its default name)`` from a YAML path or a dict (copied); only its top keys."""
    if isinstance(source, (str, os.PathLike)):
        path = os.fspath(source)
        if not os.path.exists(path):
            raise ValueError(f"sweep file {path!r} does not exist")
        with open(path) as f:
            data = yaml.safe_load(f)
        default_name = os.path.splitext(os.path.basename(path))[0]
    else:
        data, default_name = copy.deepcopy(source), "sweep"
    if not isinstance(data, dict):
        _fail("sweep", data, "expected a mapping with keys " + ", ".join(_TOP))
    bad = sorted(set(data) - set(_TOP))
    if bad:
        _fail(f"sweep key {bad[0]!r}", data[bad[0]], f"unknown key; allowed: {', '.join(_TOP)}")
    return data, default_name


def _check_base_and_space(base, space, search) -> None:
    """The base settings and the search space's domains, against each other and the search kind."""
    for where, d in (("base", base), ("space", space)):
        if not isinstance(d, dict):
            _fail(where, d, "expected a mapping")
    allowed_base = ("algo", "scenario", "hp", "env_kwargs") + BUILD_ARGS + SETTINGS
    for key in base:
        if key not in allowed_base:
            _fail(f"base.{key}", base[key], f"unknown setting; allowed: {', '.join(allowed_base)}")
    for key in ("hp", "env_kwargs"):
        if key in base and not isinstance(base[key], dict):
            _fail(f"base.{key}", base[key], "expected a mapping")
    algo_keys = _algo_keys(base.get("algo", "sac"))
    for key, dom in space.items():
        if key not in BUILD_ARGS and key not in SETTINGS and key not in algo_keys:
            _fail(f"space key {key!r}", dom, f"not a setting ({', '.join(BUILD_ARGS + SETTINGS)}) nor a "
                                             f"{str(base.get('algo', 'sac')).upper()} hyperparameter")
        _check_domain(key, dom)
    if search not in SEARCHES:
        _fail("search", search, f"expected one of {SEARCHES}")
    for key, dom in space.items():
        kind = next(iter(dom))
        if search == "grid" and kind != "grid":
            _fail(f"space.{key}", dom, "search: grid needs every domain to be a grid")
        if search != "grid" and kind == "grid" and key != "seed":
            _fail(f"space.{key}", dom, f"search: {search} samples its domains; a grid (other than seed) needs "
                                       "search: grid, use choice")
    seed_dom = space.get("seed", {})
    for s in seed_dom.get("grid", seed_dom.get("choice", [])):
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            _fail("space.seed", seed_dom, "expected run seeds, integers >= 0")
