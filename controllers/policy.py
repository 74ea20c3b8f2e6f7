"""A trained RL policy as one more controller: an SB3 model, its ``VecNormalize`` statistics and its settings.

A saved policy is four files side by side (written by ``needle_gym.rl.train``; the format, its suffixes and its
JSON schema: :mod:`needle_gym.controllers.policy_file`, which reads the shipped older files too)::

    model.json               # the settings it was trained with: algo, env_kwargs (obs_mode, u_max, filter,
                             # scenario, ...), action_repeat, history, obs_names; how it was trained; "network"
    model.weights.npz        # the network and the normalisation statistics as arrays (policy_data.py)
    model.zip                # the SB3 model (pickled: read only with trusted=True)
    model.vecnormalize.pkl   # its VecNormalize statistics (pickled: read only with trusted=True)

A model trained elsewhere (rl-baselines3-zoo, a user's script) has no ``.json``: :meth:`PolicyController.load`
refuses it naming the missing file, and :meth:`PolicyController.from_sb3` takes the model object with the
settings said out loud (``obs_mode``, ``u_max``, ``action_repeat``, ``vecnormalize``, ...).

Two ways to use it (:meth:`PolicyController.load` picks nothing for you; both are always there):

* the :class:`~needle_gym.controllers.Controller` protocol, for policies on ``"state"`` or ``"estimate"`` observations
  (without covariance)::

      ctrl = PolicyController.load("sac_estimate_paper-table3")   # a shipped policy, or a path
      ctrl.reset(batch_size)
      u = ctrl(states, t)        # states (B, 3) true state or filter estimate, t (s) -> u (B,) rad/s

  It rebuilds the env's observation ``[x, beta, gamma, x_ref, x_ref', a_prev]`` from ``states``, ``t``, the
  reference and its own last action, stacks the history, normalises with the saved statistics, acts
  deterministically every ``action_repeat`` calls (holding the action in between) and returns
  ``u = a * u_max`` with the ``u_max`` it was trained with.

* ``uses_observations = True``: :meth:`act` takes the env's own observation ``(B, d)`` (float32) every control
  period and returns normalised actions ``(B,)`` in [-1, 1] (history and action repeat handled inside), for
  measurement policies; :attr:`env_kwargs` says which env settings it expects (``obs_mode``, ``u_max``, ...):
  build the env with them (``needle_gym.studies.rollout.rollout`` does). The scenario is the caller's;
  :attr:`trained_env_kwargs` has the full training settings, scenario included.

The 3-D task (``NeedleTarget3D-v0``, the record's ``env_id``): only ``act(obs)``, on the env's own observations
(their names: the record's ``obs_names``), returning actions ``(B, 2)`` (rotation in [-1, 1], duty cycle in [0,
1]); ``uses_observations`` is True whatever the ``obs_mode``.

Action repeat: the policy decides on calls 0, k, 2k, ... after :meth:`reset` (k = ``action_repeat``) and holds
the action in between, exactly like the training env's decisions from an episode start; so call ``reset(B)``
before each batch of episodes and call it once per control period.

Loading refuses, with a ``ValueError`` naming both sides, a model whose observation shape does not match its
settings, or settings that disagree with what the caller expects (``obs_mode=``, ``obs_dim=``). This module does
not import the env or the filters (nothing of ``needle_gym`` outside ``needle_gym.controllers``);
stable-baselines3 is imported only when a model is loaded.
"""

from __future__ import annotations

import os

import numpy as np

from .base import check_states, check_time
from .history import HistoryBuffer, check_history_reduce, history_window
from .observation import check_obs_mode, observation_bounds, observation_names
from .policy_file import (
    DEFAULT_ENV_ID,
    FORMAT,
    PolicyFile,
    find_policy,
    policy_paths,
    read_policy,
)
from .policy_load import load_data_only, load_pickled, normalization_of
from .references import evaluate_reference

__all__ = ["PolicyController", "policy_paths"]

#: env settings a policy's caller chooses itself (never in :attr:`PolicyController.env_kwargs`)
_CALLER_KEYS = ("scenario", "reference")
#: env settings that choose what feeds a Controller-protocol policy (the caller's filter or the true state)
_FEED_KEYS = ("obs_mode", "filter", "filter_options", "include_cov", "estimate_curvature")
#: observation bounds of the state components (estimates are clipped to them, as the env does)
_STATE_LOW, _STATE_HIGH = observation_bounds(("x", "beta", "gamma"))


class PolicyController:
    """A trained policy (see the module docstring). Build it with :meth:`load`, or :meth:`from_sb3` for a model
    trained elsewhere.

    Arguments: ``model`` and ``meta`` (the JSON dict or its :class:`~needle_gym.controllers.policy_file.PolicyFile`
    record).

    Attributes: ``model`` (the SB3 model), ``meta`` (the JSON settings), ``trained_env_kwargs`` (all the env
    settings it was trained with, scenario included), ``env_kwargs`` (those a caller must build its env with:
    ``u_max`` and the like, plus ``obs_mode`` / ``filter`` for observation policies; never ``scenario`` or
    ``reference``), ``obs_mode``, ``u_max`` (rad/s), ``action_repeat``, ``history``,
    ``history_stride`` (frames every that many control periods), ``history_reduce`` (``"last"``, ``"mean"`` or
    ``"geometric"``, :mod:`needle_gym.controllers.history`), ``obs_dim`` (one frame),
    ``uses_observations``.
    """

    #: class default; each instance sets it: True for measurement (and covariance) policies, which need the env's
    #: own observations (``act``), False for state / estimate policies (the ``Controller`` protocol suffices)
    uses_observations = True

    def __init__(self, model, meta: dict | PolicyFile, obs_mean=None, obs_var=None, clip_obs: float = 10.0,
                 epsilon: float = 1e-8, reference=None):
        rec = meta if isinstance(meta, PolicyFile) else PolicyFile.from_meta(meta)
        self.model = model
        self.meta = rec.meta
        self.trained_env_kwargs = dict(rec.env_kwargs)
        self.obs_mode = rec.obs_mode
        self.include_cov = rec.include_cov
        # a filter with the curvature as a state: kappa_hat (and sd_kappa) in the observation, which states (B, 3)
        # cannot rebuild: such a policy acts on the env's observations
        self.estimate_curvature = bool(self.trained_env_kwargs.get("estimate_curvature", False))
        self.env_id = rec.env_id
        if self.env_id == DEFAULT_ENV_ID:
            self.names = observation_names(self.obs_mode, self.include_cov, self.estimate_curvature)
            self.uses_observations = self.obs_mode == "measurement" or self.include_cov or self.estimate_curvature
            self.u_max = float(self.trained_env_kwargs.get("u_max", 0.5))
        else:  # another env (the 3-D task): its observation layout is the record's, its actions the model's
            if not rec.obs_names:
                raise ValueError(f"a policy record of env_id={self.env_id!r} must list its obs_names")
            self.names = tuple(rec.obs_names)
            self.uses_observations = True
            self.u_max = self.trained_env_kwargs.get("u_max")  # None: the env's default
        self.obs_dim = len(self.names)
        act_space = getattr(model, "action_space", None)  # a stand-in without one: the 2-D env's Box(-1, 1, (1,))
        self.action_shape = tuple(act_space.shape) if act_space is not None else (1,)
        self._act_low = np.asarray(getattr(act_space, "low", -1.0), dtype=np.float64)
        self._act_high = np.asarray(getattr(act_space, "high", 1.0), dtype=np.float64)
        self._per_row = () if self.action_shape == (1,) else self.action_shape  # the 2-D env's actions: (B,)
        # the env settings a caller must build its env with (rollout / closed-loop study merge them with their
        # own): never scenario or reference (the caller's choice, passed separately); for Controller-protocol
        # policies not obs_mode / filter either (the caller decides what feeds the policy)
        drop = set(_CALLER_KEYS) | (set() if self.uses_observations else set(_FEED_KEYS))
        self.env_kwargs = {k: v for k, v in self.trained_env_kwargs.items() if k not in drop}
        self.action_repeat = rec.action_repeat
        self.history = rec.history
        self.history_stride = rec.history_stride
        self.history_reduce = rec.history_reduce
        # control periods the stacked frames span (needle_gym.controllers.history)
        self._window = history_window(self.history, self.history_stride, self.history_reduce)
        want = (self.history * self.obs_dim,)
        shape = tuple(model.observation_space.shape)
        if shape != want:
            raise ValueError(
                f"model observation shape {shape} does not match its settings: obs_mode={self.obs_mode!r}"
                f" (include_cov={self.include_cov}, env_id={self.env_id!r}) x history={self.history} needs {want}"
            )
        if obs_mean is not None and np.shape(obs_mean) != want:
            raise ValueError(f"VecNormalize statistics have shape {np.shape(obs_mean)}, the model needs {want}")
        self.obs_mean = None if obs_mean is None else np.asarray(obs_mean, dtype=np.float64)
        self.obs_sd = None if obs_var is None else np.sqrt(np.asarray(obs_var, dtype=np.float64) + epsilon)
        self.clip_obs = float(clip_obs)
        if reference is not None and not callable(reference):
            raise ValueError(f"reference must be None or a callable ref(t) -> [r, r', r'', r'''], got {reference!r}")
        self.reference = reference
        self.reset(0)

    # -- loading -----------------------------------------------------------------------------------------------
    @classmethod
    def from_sb3(cls, model, *, obs_mode: str, u_max: float, action_repeat: int = 1, vecnormalize=None,
                 history: int = 1, history_stride: int = 1, history_reduce: str = "last", include_cov: bool = False,
                 reference=None, env_kwargs: dict | None = None) -> PolicyController:
        """A policy from an SB3 model trained elsewhere (rl-baselines3-zoo's, a user's script), without the
        ``.json`` the project's trainer writes: say what it was trained on.

        ``model``: the SB3 model object (e.g. ``SAC.load("logs/sac/NeedleSteering-v0_1/best_model.zip")``);
        ``obs_mode``, ``u_max`` (rad/s), ``include_cov``: the env settings it was trained with (the zoo's default
        env: ``obs_mode="estimate"``, ``u_max=0.5``); ``action_repeat``, ``history``, ``history_stride``,
        ``history_reduce``: the decisions and frames it acts on, as :mod:`needle_gym.controllers.history` stacks them
        (``VecObservationHistory``; SB3's ``VecFrameStack`` pads an episode start with zeros instead, so a
        frame-stacked model sees other first frames); ``vecnormalize``: its observation statistics, a
        ``VecNormalize`` or the path of its ``.pkl`` (``vecnormalize.pkl`` in a zoo run's folder), or None;
        ``reference``: as :meth:`load`; ``env_kwargs``: further env settings it was trained with (``filter``,
        ``max_time``, ...; kept in :attr:`trained_env_kwargs`). A ``ValueError`` names any setting that
        disagrees with the model (observation shape, action space)."""
        for name in ("predict", "observation_space", "action_space"):
            if not hasattr(model, name):
                raise ValueError(f"model must be a stable-baselines3 model (with predict, observation_space and "
                                 f"action_space), got {type(model).__name__} without {name!r}")
        act = model.action_space
        if getattr(act, "shape", None) != (1,):
            raise ValueError(f"the model acts on {act!r}; the needle env's action space is Box(-1, 1, (1,))")
        check_obs_mode(obs_mode)
        if isinstance(u_max, bool) or not isinstance(u_max, (int, float, np.integer, np.floating)) \
                or not np.isfinite(u_max) or u_max <= 0:
            raise ValueError(f"u_max must be the rotation speed > 0 rad/s the model was trained with, got "
                             f"u_max={u_max!r}")
        if not isinstance(include_cov, (bool, np.bool_)):
            raise ValueError(f"include_cov must be True or False, got include_cov={include_cov!r}")
        if include_cov and obs_mode != "estimate":
            raise ValueError(f"include_cov=True needs obs_mode='estimate', got obs_mode={obs_mode!r}")
        for name, value in (("action_repeat", action_repeat), ("history", history),
                            ("history_stride", history_stride)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {name}={value!r}")
        kw = dict(env_kwargs or {})
        kw.update(obs_mode=obs_mode, u_max=float(u_max))
        if include_cov:
            kw["include_cov"] = True
        meta = dict(format=FORMAT, algo=type(model).__name__, env_kwargs=kw, action_repeat=int(action_repeat),
                    history=int(history), history_stride=int(history_stride),
                    history_reduce=check_history_reduce(history_reduce),
                    obs_names=list(observation_names(obs_mode, include_cov, bool(kw.get("estimate_curvature")))),
                    source="PolicyController.from_sb3")
        mean = var = None
        clip, eps = 10.0, 1e-8
        if vecnormalize is not None:
            norm = normalization_of(vecnormalize)
            if norm.norm_obs:
                mean, var = norm.obs_rms.mean, norm.obs_rms.var
            clip, eps = norm.clip_obs, norm.epsilon
        return cls(model, meta, mean, var, clip, eps, reference=reference)

    @classmethod
    def load(cls, path: str, *, obs_mode: str | None = None, obs_dim: int | None = None, reference=None,
             device: str = "cpu", trusted: bool = False) -> PolicyController:
        """Load ``path`` (the model's .zip, .json or stem, or a shipped policy's name such as
        ``"sac_estimate_paper-table3"``: :func:`~needle_gym.controllers.policy_file.find_policy`). ``obs_mode`` /
        ``obs_dim`` (per frame): refuse a policy trained on other observations with a ``ValueError``. ``reference``: the
        x-reference the policy is to track (callable ``ref(t) -> [r, r', r'', r''']``; default: the regulation to 0 it
        was trained on).

        By default only data is read: the record's ``network`` and ``<stem>.weights.npz``
        (:mod:`needle_gym.controllers.policy_data`); nothing in the files runs. ``trusted=True`` reads SB3's
        ``.zip`` and the ``.vecnormalize.pkl`` instead, which RUN CODE when unpickled: only for files you made or
        trust. A record that says its observations were normalised refuses to load without its statistics."""
        if not isinstance(trusted, bool):
            raise ValueError(f"trusted must be True or False, got trusted={trusted!r}")
        path = find_policy(path)
        zip_path, norm_path, json_path = policy_paths(path)
        if os.path.exists(zip_path) and not os.path.exists(json_path):
            raise ValueError(f"{json_path} is missing: load() reads a policy the project's trainer saved (model, "
                             f"its .json settings, its VecNormalize statistics). For a model trained elsewhere "
                             f"(rl-zoo, your own script) use PolicyController.from_sb3(SAC.load({zip_path!r}), "
                             f"obs_mode=..., u_max=..., action_repeat=..., vecnormalize=...)")
        rec = read_policy(path)
        kw = rec.env_kwargs
        mode = rec.obs_mode
        if obs_mode is not None and obs_mode != mode:
            raise ValueError(
                f"{zip_path} was trained on obs_mode={mode!r} observations; it cannot act on obs_mode={obs_mode!r}"
            )
        names = observation_names(mode, rec.include_cov, bool(kw.get("estimate_curvature", False)))
        if obs_dim is not None and obs_dim != len(names):
            raise ValueError(
                f"{zip_path} expects {len(names)} observation components per frame ({', '.join(names)}), "
                f"got obs_dim={obs_dim}"
            )
        ref_name = kw.get("reference", "regulate")
        if reference is None and ref_name not in (None, "regulate"):
            raise ValueError(f"{zip_path} was trained on reference={ref_name!r}: pass reference=<callable>")
        normalized = bool((rec.meta.get("normalize") or {}).get("norm_obs", False))
        load = load_data_only if not trusted else load_pickled
        model, (mean, var, clip, eps) = load(path, (zip_path, norm_path, json_path), rec, normalized, device)
        return cls(model, rec, mean, var, clip, eps, reference=reference)

    # -- state -------------------------------------------------------------------------------------------------
    def reset(self, batch_size: int) -> None:
        """Forget history, held action and the decision counter; prepare for ``batch_size`` series."""
        b = int(batch_size)
        self._n = b
        self._hist = None
        self._count = 0
        self._a = np.zeros((b,) + self._per_row)

    def normalize(self, stacked: np.ndarray) -> np.ndarray:
        """The saved VecNormalize transform of stacked observations ``(B, history * obs_dim)``."""
        x = np.asarray(stacked, dtype=np.float64)
        if self.obs_mean is not None:
            x = np.clip((x - self.obs_mean) / self.obs_sd, -self.clip_obs, self.clip_obs)
        return x.astype(np.float32)

    def act(self, obs) -> np.ndarray:
        """Normalised actions ``(B,)`` in [-1, 1] for the env's observations ``(B, obs_dim)`` of this period (the
        3-D task: ``(B, 2)`` in its action space's bounds)."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(
                f"obs must have shape (B, {self.obs_dim}) = {', '.join(self.names)} (obs_mode={self.obs_mode!r}),"
                f" got {obs.shape}"
            )
        b = obs.shape[0]
        if self._hist is None or self._hist.buf.shape[0] != b or self._count == 0:
            if self._n != b:
                self.reset(b)
            self._hist = HistoryBuffer(b, self._window, self.obs_dim)
            self._hist.fill(slice(None), obs)
        else:
            self._hist.push(obs)
        if self._count % self.action_repeat == 0:
            x = self.normalize(self._hist.stack(self.history, self.history_stride, self.history_reduce))
            a, _ = self.model.predict(x, deterministic=True)
            a = np.asarray(a, dtype=np.float64).reshape((b,) + self._per_row)
            self._a = np.clip(a, self._act_low, self._act_high) if self._per_row else np.clip(a, -1.0, 1.0)
        self._count += 1
        return self._a.astype(np.float32)

    def observation(self, states, t) -> np.ndarray:
        """The env's observation ``(B, obs_dim)`` rebuilt from ``states`` (B, 3), ``t`` and the last action."""
        if self.env_id != DEFAULT_ENV_ID:
            raise ValueError(f"a policy of env_id={self.env_id!r} acts on the env's observations: act(obs)")
        if self.uses_observations:
            extra = [n for n, on in (("include_cov", self.include_cov), ("estimate_curvature", self.estimate_curvature))
                     if on]
            raise ValueError(
                f"a policy on obs_mode={self.obs_mode!r}" + "".join(f" with {n}" for n in extra)
                + " cannot act on states (B, 3); feed its env observations to act(obs)"
            )
        s = check_states(states)
        b = s.shape[0]
        tt = check_time(t, b)
        if self._a.shape[0] != b:
            self.reset(b)
        if self.reference is None:
            r = np.zeros((b, 4))
        else:
            r = evaluate_reference(self.reference, tt)
        obs = np.empty((b, 6), dtype=np.float32)
        obs[:, :3] = np.clip(s, _STATE_LOW, _STATE_HIGH)
        obs[:, 3], obs[:, 4], obs[:, 5] = r[:, 0], r[:, 1], self._a
        return obs

    def __call__(self, states, t) -> np.ndarray:
        """Rotation speeds ``u`` (B,) rad/s for ``states`` (B, 3) at times ``t`` (the Controller protocol)."""
        return self.u_max * self.act(self.observation(states, t)).astype(np.float64)

    def weights_digest(self) -> str | None:
        """First 12 hex digits of the SHA-256 of the model's parameters (its torch ``state_dict``, names and
        values) and the normalisation statistics; None for a model without a ``policy.state_dict``. Two
        policies with the same settings but other weights (a retrained one) differ here, so the studies' cell
        stores, which key a cell by ``repr(controller)``, do not hand a retrained policy the old one's results."""
        if getattr(self, "_digest", False) is False:
            import hashlib

            state = getattr(getattr(self.model, "policy", None), "state_dict", None)
            if state is None:
                self._digest = None
            else:
                h = hashlib.sha256()
                for name, value in state().items():
                    h.update(name.encode())
                    h.update(value.detach().cpu().numpy().tobytes())
                for a in (self.obs_mean, self.obs_sd):
                    h.update(b"-" if a is None else np.ascontiguousarray(a).tobytes())
                self._digest = h.hexdigest()[:12]
        return self._digest

    def __repr__(self) -> str:
        digest = self.weights_digest()
        env = f"env_id={self.env_id!r}, " if self.env_id != DEFAULT_ENV_ID else ""
        return (f"PolicyController({env}algo={self.meta.get('algo')!r}, obs_mode={self.obs_mode!r}, "
                f"u_max={self.u_max}, action_repeat={self.action_repeat}, history={self.history}"
                + (f", history_stride={self.history_stride}" if self.history_stride > 1 else "")
                + (f", history_reduce={self.history_reduce!r}" if self.history_reduce != "last" else "")
                + (f", weights={digest}" if digest else "") + ")")
