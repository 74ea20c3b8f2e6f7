"""The seam between the plant and the filters: a batched filter running inside the env (``obs_mode="estimate"``).

The filter is told only what a clinician would know: the scenario's NOMINAL curvature (its process model is
:func:`needle_gym.estimation.model.needle_models` with ``kappa = scenario.kappa``), the NOMINAL measurement-noise
variance ``scenario.noise.variance``, and the prior of the start state (mean ``scenario.start``, covariance
``P0`` of :func:`~needle_gym.estimation.model.default_filter_setup` plus ``diag(scenario.start_std^2)``); never the
true curvature or the true noise. At each env step it predicts with the applied rotation speed and updates with
the new frame (no update on a dropped frame). A new episode resets the rows of its envs to the prior.

``filter_options`` (all optional): ``Q``, ``P0`` (override the defaults), ``Q_scale``, ``P0_scale`` (multiply
them), ``x0_offset`` (added to the prior mean: a biased initial estimate), ``start_prior`` (the start block of
``P0``, :func:`start_covariance`: ``"design"``, the default, or ``"scenario"``), and any keyword option of
:func:`needle_gym.filters.make_filter` (``rho``, ``spread``, ``timing``, ``b``, ...). Filter rows that fail (a Cholesky
failure, a non-finite estimate) are marked diverged and frozen (``on_failure="mark"``), never raised, so one bad
episode cannot stop a batch; ``diverged`` tells which, the envs report it as ``info["filter_diverged"]`` and the
first divergence warns (:class:`FilterDivergedWarning`). The observation then holds the row's last estimate before
it diverged (the filter keeps the frozen state) until that env resets, when the row starts again from the prior.

A sigma-point preset gets ``compiled=`` :func:`needle_gym.estimation.compiled_model.needle_compiled_model` (the
model as numba code): the filters' compiled kernel takes each step in one call, for one env and for a small batch
(up to :data:`needle_gym.filters.kernel.COMPILED_MAX_ROWS` envs; a larger batch runs the generic code, faster there),
every preset with and without the curvature state (where an option is outside it, the generic code runs:
:mod:`needle_gym.filters.compiled_steps`). Each row of a batch on the kernel computes what a single env's filter
computes, bit for bit. ``filter_options={"compiled": None}`` runs the generic NumPy code.

``estimate_curvature=True`` (MODEL.md §3.1): the filter runs on ``[x, beta, gamma, log k']`` with the augmented
model (:func:`~needle_gym.estimation.model.needle_models` ``(estimate_curvature=True)``), prior ``log k' ~ N(log k,
0.45^2)`` (radius 50-300 mm at +/-2 sd) and a random walk of variance ``1e-7`` per step
(:func:`~needle_gym.estimation.model.default_filter_setup`; options ``log_kappa_sd0``, ``log_kappa_q``; a ``Q`` or
``P0`` of ``(3, 3)`` is completed by them). :attr:`EnvEstimator.x` and :attr:`EnvEstimator.P` stay the reduced
``[x, beta, gamma]`` estimate and its covariance block (what controllers take); the curvature is
:attr:`EnvEstimator.curvature_estimate` ``exp(log k')`` (1/mm) with sd ``curvature_estimate_sd`` (1/mm, to first
order: ``k_hat`` times the sd of ``log k'``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping

import numpy as np

from needle_gym.controllers.observation import observation_bounds, observation_names

__all__ = ["FilterDivergedWarning", "EnvEstimator", "make_env_estimator", "filter_prior",
           "start_covariance", "START_PRIORS", "START_SD_FLOOR", "warn_diverged", "env_filter"]

_OPTION_KEYS = ("Q", "P0", "Q_scale", "P0_scale", "x0_offset", "start_prior", "log_kappa_sd0", "log_kappa_q")
#: ``start_prior`` values (:func:`start_covariance`)
START_PRIORS = ("design", "scenario")
#: sds (x mm, beta rad, gamma rad) below which ``start_prior="scenario"`` does not shrink a start component: a start
#: the scenario fixes (sd 0) is known to the insertion guide's setting, assumed 0.01 mm / 0.1 deg / 0.2 deg
START_SD_FLOOR = (0.01, float(np.radians(0.1)), float(np.radians(0.2)))
_AUG_KEYS = ("log_kappa_sd0", "log_kappa_q")


def _bounds(include_cov: bool, estimate_curvature: bool) -> tuple[np.ndarray, np.ndarray]:
    """Observation bounds of the estimate (and its sds): the head of the one layout,
    needle_gym.controllers.observation."""
    names = observation_names("estimate", include_cov, estimate_curvature)
    return observation_bounds(names[: len(names) - 3])  # without x_ref, x_ref_rate, a_prev


_LOW, _HIGH = _bounds(True, False)
_X_HI, _A_HI = float(_HIGH[0]), float(_HIGH[1])  # the same bounds as floats
_AUG_BOUNDS = {cov: _bounds(cov, True) for cov in (False, True)}  # with kappa_hat (and sd_kappa)
_AUG_ROW = tuple(zip(_AUG_BOUNDS[False][0].tolist(), _AUG_BOUNDS[False][1].tolist()))  # the same bounds as floats


def _kappa1(log_kappa: float) -> float:
    """:func:`_kappa` of one float (the single env's path): ``inf`` past exp's range, NaN stays NaN."""
    try:
        return math.exp(log_kappa)
    except OverflowError:
        return math.inf


def _complete(M: np.ndarray, full: np.ndarray, name: str) -> np.ndarray:
    """A ``(3, 3)`` ``Q``/``P0`` of the reduced state completed by the curvature entries of ``full`` ``(4, 4)``."""
    if M.shape == (3, 3):
        out = full.copy()
        out[:3, :3] = M
        return out
    if M.shape != (4, 4):
        raise ValueError(f"{name} must be (3, 3) or (4, 4) with estimate_curvature=True, got shape {M.shape}")
    return M


def _matrix(value, name: str) -> np.ndarray:
    """The filter option ``name`` as a float array; ``ValueError`` naming it for a string, a ragged nesting or
    anything else NumPy cannot make a float array of."""
    try:
        if isinstance(value, (str, bytes)):
            raise TypeError("a string")
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"filter option {name} must be an array of numbers, got {name}={value!r} ({err})") from None


def _scale(opts: dict, name: str, zero_ok: bool) -> float:
    """The option ``name`` popped from ``opts`` (default 1): a finite real number, >= 0 (``Q_scale``: a zero ``Q``
    is a model) or > 0 (``P0_scale``: a zero ``P0`` cannot be factored); ``ValueError`` naming it otherwise."""
    v = opts.pop(name, 1.0)
    real = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
    if not (real and np.isfinite(v) and (v >= 0 if zero_ok else v > 0)):
        raise ValueError(f"filter option {name} must be a finite number {'>= 0' if zero_ok else '> 0'}, got "
                         f"{name}={v!r}")
    return float(v)


def start_covariance(scenario, design_P0: np.ndarray, start_prior="design") -> np.ndarray:
    """The ``(3, 3)`` prior covariance of the start ``[x, beta, gamma]`` that the env's filter is given.

    ``"design"`` (the default; the paper's tables): the design prior ``design_P0`` (``diag(R0, (2 deg)^2,
    (5 deg)^2)``, :func:`~needle_gym.estimation.model.default_filter_setup`) plus the scenario's start spread
    ``diag(start_std^2)``. ``"scenario"``: what the scenario says about the start and nothing else,
    ``diag(max(start_std, START_SD_FLOOR)^2)``: the paper's scenarios start at the known ``s0`` (sd 0, so the
    floor :data:`START_SD_FLOOR`), ``wide-start`` draws ``x0 ~ N(-3, 1.5^2)`` mm. Either is fixed by the
    scenario before any run: never from a run's own draw.
    """
    if not isinstance(start_prior, str) or start_prior not in START_PRIORS:
        raise ValueError(f"filter option start_prior must be one of {START_PRIORS}, got start_prior={start_prior!r}")
    std = np.asarray(scenario.start_std, dtype=np.float64)
    if start_prior == "design":
        return np.asarray(design_P0, dtype=np.float64)[:3, :3] + np.diag(np.square(std))
    return np.diag(np.square(np.maximum(std, START_SD_FLOOR)))


def filter_prior(config, options: dict | None = None, estimate_curvature: bool = False):
    """``(x0 (n,), P0 (n, n), Q (n, n), R (1, 1), overrides)`` of the env's filter for ``config``; ``n = 3``, or
    4 with ``estimate_curvature`` (``x0[3] = log k``, the nominal; module docstring)."""
    from needle_gym.estimation.model import default_filter_setup

    if options is not None and not isinstance(options, Mapping):
        raise TypeError(f"filter_options must be None or a dict of filter options (module docstring), got "
                        f"filter_options={options!r} (a {type(options).__name__})")
    opts = dict(options or {})
    sc = config.scenario
    if not estimate_curvature:
        bad = [k for k in _AUG_KEYS if k in opts]
        if bad:
            raise ValueError(f"filter options {bad} apply only with estimate_curvature=True")
        setup = default_filter_setup(sc.noise.variance)
        start_P0 = start_covariance(sc, setup["P0"], opts.pop("start_prior", "design"))
        Q = _matrix(opts.pop("Q", setup["Q"]), "Q") * _scale(opts, "Q_scale", True)
        P0 = _matrix(opts.pop("P0", start_P0), "P0")
        P0 = P0 * _scale(opts, "P0_scale", False)
        x0 = np.asarray(sc.start, dtype=np.float64) + _matrix(opts.pop("x0_offset", (0.0, 0.0, 0.0)), "x0_offset")
        if x0.shape != (3,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0_offset must be 3 finite numbers [x, beta, gamma], got {x0 - np.asarray(sc.start)!r}")
        return x0, P0, Q, sc.noise.R, opts  # R: the sensor's nominal covariance (needle_gym.plant.ultrasound)
    aug = {k: float(opts.pop(k)) for k in _AUG_KEYS if k in opts}
    setup = default_filter_setup(sc.noise.variance, estimate_curvature=True, **aug)
    Q = _complete(_matrix(opts.pop("Q", setup["Q"]), "Q"), setup["Q"], "Q")
    Q = Q * _scale(opts, "Q_scale", True)
    P0 = setup["P0"].copy()
    P0[:3, :3] = start_covariance(sc, setup["P0"], opts.pop("start_prior", "design"))
    P0 = _complete(_matrix(opts.pop("P0", P0), "P0"), P0, "P0") * _scale(opts, "P0_scale", False)
    off = _matrix(opts.pop("x0_offset", (0.0, 0.0, 0.0)), "x0_offset")
    mean = np.append(np.asarray(sc.start, dtype=np.float64), np.log(sc.kappa))
    if off.shape not in ((3,), (4,)) or not np.all(np.isfinite(off)):
        raise ValueError(f"x0_offset must be 3 or 4 finite numbers [x, beta, gamma(, log k')], got {off!r}")
    return mean + np.append(off, 0.0)[:4], P0, Q, sc.noise.R, opts


def _kappa(log_kappa: np.ndarray) -> np.ndarray:
    """``exp(log k')``; ``inf`` without a warning where a diverged curvature state has run past exp's range (the
    value the studies count as an invalid ``k_hat``: ``Rollout.curvature_fallback``, the sweep's ``k_hat_invalid``)."""
    with np.errstate(over="ignore"):
        return np.exp(log_kappa)


class FilterDivergedWarning(UserWarning):
    """The env's filter marked a row diverged: that env's estimate is frozen until it resets."""


def warn_diverged(est) -> None:
    """Warn once per estimator (its ``_warned``), the first time one of its rows is marked diverged (its
    ``diverged``, ``name``); :class:`needle_gym.target3d.estimation.Estimator3D` warns with it too."""
    d = est.diverged
    if d.any():
        est._warned = True
        warnings.warn(f"the env's filter {est.name!r} diverged in env(s) {np.flatnonzero(d).tolist()[:10]}: frozen "
                      "at its last estimate until the env resets (info['filter_diverged'])", FilterDivergedWarning,
                      stacklevel=4)


def env_filter(filter, fx, hx, x0, P0, Q, R, overrides: dict, options, compiled=None):
    """``(filter, name)``: an env's filters on the model ``fx, hx`` from ``filter``, a preset name of
    :func:`needle_gym.filters.list_filters` (built by ``make_filter`` with ``overrides``, diverged rows marked, not
    raised; ``compiled``, the model as numba code, for a sigma-point preset) or a factory ``(fx, hx, x0, P0, Q, R,
    **overrides) -> filter``; the filters' errors name the env's arguments (``options``: the user's
    ``filter_options``). The 2-D env's :class:`EnvEstimator` and the 3-D env's
    :class:`~needle_gym.target3d.estimation.Estimator3D` build theirs here."""
    from needle_gym import filters

    if isinstance(filter, str):
        if filter not in filters.list_filters():
            raise ValueError(f"filter must be one of {filters.list_filters()} or a factory, got filter={filter!r}")
        overrides.setdefault("on_failure", "mark")
        if filter != "ekf" and compiled is not None:
            overrides.setdefault("compiled", compiled)
        try:
            return filters.make_filter(filter, fx, hx, x0, P0, Q, R, **overrides), filter
        except (TypeError, ValueError) as err:  # the filters' message, with the env's argument names
            raise type(err)(f"filter={filter!r} with filter_options={options!r}: {err}") from err
    if callable(filter):
        return filter(fx=fx, hx=hx, x0=x0, P0=P0, Q=Q, R=R, **overrides), getattr(filter, "__name__", repr(filter))
    raise ValueError(f"filter must be a preset name in {filters.list_filters()} or a factory "
                     f"(fx, hx, x0, P0, Q, R, **options) -> filter, got filter={filter!r}")


class EnvEstimator:
    """``batch_size`` filters of one kind for the envs of a (vector) env, with per-env resets."""

    _warned = False  # a diverged row has been warned of (the instance sets it)

    def __init__(self, filter, config, batch_size: int, options: dict | None = None, *,
                 estimate_curvature: bool = False):
        from needle_gym.estimation.model import needle_models

        self.config = config
        self.estimate_curvature = aug = bool(estimate_curvature)
        self.x0, self.P0, Q, R, overrides = filter_prior(config, options, aug)
        fx, hx = needle_models(dt=config.dt, kappa=config.scenario.kappa, estimate_curvature=aug)
        x0 = np.tile(self.x0, (batch_size, 1))
        compiled = None
        if isinstance(filter, str) and filter != "ekf" and "compiled" not in overrides:
            from needle_gym.estimation.compiled_model import needle_compiled_model  # (imports numba)

            compiled = needle_compiled_model(dt=config.dt, kappa=config.scenario.kappa)
        self.filter, self.name = env_filter(filter, fx, hx, x0, self.P0, Q, R, overrides, options, compiled=compiled)
        self.batch_size = batch_size
        # the filter runs the package's needle model (not one a factory brought): copies rebuild it
        self._package_model = getattr(self.filter, "fx", None) is fx and getattr(self.filter, "hx", None) is hx

    # The package's model callables are closures: pickle without them and rebuild them (subprocess vector envs). A
    # model a user's factory brought stays the filter's own (a copy keeps it; pickling needs it to pickle).
    def __getstate__(self):
        import copy

        state = dict(self.__dict__)
        if self._package_model:
            f = copy.copy(self.filter)
            f.fx = f.hx = None
            state["filter"] = f
        return state

    def __setstate__(self, state):
        from needle_gym.estimation.model import needle_models

        self.__dict__.update(state)
        if self.__dict__.get("_package_model", True):
            self.filter.fx, self.filter.hx = needle_models(dt=self.config.dt, kappa=self.config.scenario.kappa,
                                                           estimate_curvature=self.estimate_curvature)

    @property
    def x(self) -> np.ndarray:
        """``(B, 3)`` the estimate of ``[x, beta, gamma]`` (with ``estimate_curvature``: the filter's first 3)."""
        return self.filter.x[:, :3] if self.estimate_curvature else self.filter.x

    @property
    def P(self) -> np.ndarray:
        """``(B, 3, 3)`` its covariance (with ``estimate_curvature``: the block of the filter's ``(B, 4, 4)``)."""
        return self.filter.P[:, :3, :3] if self.estimate_curvature else self.filter.P

    @property
    def curvature_estimate(self) -> np.ndarray:
        """``(B,)`` ``k_hat = exp(log k')`` in 1/mm (``estimate_curvature`` only; inf for a curvature state that
        has run off, :func:`_kappa`)."""
        if self.batch_size == 1:
            return np.array([_kappa1(self.filter.x[0, 3].item())])
        return _kappa(self.filter.x[:, 3])

    @property
    def curvature_estimate_sd(self) -> np.ndarray:
        """``(B,)`` sd of ``k_hat`` in 1/mm, to first order ``k_hat sqrt(P[3, 3])`` (``estimate_curvature`` only)."""
        if self.batch_size == 1:
            k, p = _kappa1(self.filter.x[0, 3].item()), self.filter.P[0, 3, 3].item()
            return np.array([k * math.sqrt(p if p > 0.0 else 0.0)])
        with np.errstate(over="ignore"):  # inf for a curvature state that ran off, as k_hat (no warning)
            return _kappa(self.filter.x[:, 3]) * np.sqrt(np.maximum(self.filter.P[:, 3, 3], 0.0))

    @property
    def diverged(self) -> np.ndarray:
        return getattr(self.filter, "diverged", np.zeros(self.batch_size, dtype=bool))

    def reset_rows(self, idx) -> None:
        """Rows ``idx`` start a new episode from the prior (the frame at t = 0 is not used: it carries no more
        than the prior's x variance R0 already says)."""
        self.filter.reset_rows(idx, self.x0, self.P0)

    def step(self, y, u) -> None:
        """Predict with rotation speeds ``u`` (B,) rad/s, update with frames ``y`` (B,) mm (NaN: no update).

        A single env passes Python floats, which the compiled kernel takes without further checks. The first
        step at which a row is marked diverged warns (once per estimator, :class:`FilterDivergedWarning`)."""
        if self.batch_size == 1 and isinstance(y, float):
            self.filter.step(y, u)
        else:
            self.filter.step(np.reshape(y, (self.batch_size, 1)), np.reshape(u, (self.batch_size, 1)))
        if not self._warned and getattr(self.filter, "_any_diverged", True):  # (a BatchFilter keeps the flag)
            warn_diverged(self)

    def observation(self, include_cov: bool) -> np.ndarray:
        """``(B, 3)`` estimates, or ``(B, 6)`` with the standard deviations, clipped to the observation bounds;
        with ``estimate_curvature`` ``(B, 4)`` / ``(B, 8)``: ``kappa_hat`` after the angles (``sd_kappa`` after
        ``sd_gamma``), the layout of :func:`needle_gym.controllers.observation.observation_names`."""
        x = self.filter.x
        if self.estimate_curvature:
            k = _kappa(x[:, 3:])
            out = np.concatenate([x[:, :3], k], axis=1)
            if include_cov:
                sd = np.sqrt(np.maximum(np.diagonal(self.filter.P, axis1=1, axis2=2), 0.0))
                sd[:, 3:] *= k
                out = np.concatenate([out, sd], axis=1)
            low, high = _AUG_BOUNDS[include_cov]
            return np.minimum(np.maximum(out, low), high)
        if include_cov:
            sd = np.sqrt(np.maximum(np.diagonal(self.filter.P, axis1=1, axis2=2), 0.0))
            out = np.concatenate([x, sd], axis=1)
            return np.minimum(np.maximum(out, _LOW), _HIGH)  # np.clip's result, without its Python wrapper
        return np.minimum(np.maximum(x, _LOW[:3]), _HIGH[:3])

    def observation_row(self, include_cov: bool) -> list:
        """Row 0 of :meth:`observation` as Python floats (the single env, without NumPy's small-array calls)."""
        if include_cov:
            return self.observation(include_cov)[0].tolist()
        if self.estimate_curvature:
            x0, x1, x2, lk = self.filter.x[0].tolist()
            return [lo if v < lo else hi if v > hi else v for v, (lo, hi) in zip((x0, x1, x2, _kappa1(lk)), _AUG_ROW)]
        x0, x1, x2 = self.filter.x[0].tolist()
        hi, pi = _X_HI, _A_HI
        return [-hi if x0 < -hi else hi if x0 > hi else x0, -pi if x1 < -pi else pi if x1 > pi else x1,
                -pi if x2 < -pi else pi if x2 > pi else x2]


def make_env_estimator(filter, config, batch_size: int, options: dict | None = None, *,
                       estimate_curvature: bool = False, rows: bool = False) -> EnvEstimator:
    """The env's filter: ``filter`` is a preset name of :func:`needle_gym.filters.list_filters` or a factory.

    ``rows`` (a small vector env) is accepted for the envs' settings and changes nothing: on the compiled kernel one
    batched filter computes in each row what ``batch_size`` single filters would, bit for bit (a batch past
    :data:`needle_gym.filters.kernel.COMPILED_MAX_ROWS` runs the generic code)."""
    return EnvEstimator(filter, config, batch_size, options, estimate_curvature=estimate_curvature)
