"""Hyperparameters of the sigma-point filter: one small frozen dataclass (as dynamax keeps its parameters).

Every choice is independent of the others:

* ``sqrt``: matrix square root for the sigma points - ``"cholesky"`` (standard UKF) or ``"svd"`` (paper
  sec. 3.1: eigen-decomposition of the symmetric covariance with ``|eigenvalues|``; the gain then uses the
  eigen pseudo-inverse of ``P_yy``, MODEL.md C16);
* ``adaptive``: ``None`` (off), ``"two-segment"`` (eqs. 17-19 / 47-49) or ``"three-segment"`` (MODEL.md §5.5), with
  ``timing`` ``"paper"``/``"yang"`` and ``inflation`` ``"yang"``/``"paper"`` (see :mod:`needle_gym.filters.adaptive`);
* ``noise``: ``None`` (R fixed), ``"sage-husa"`` (eqs. 20-21 / 38-41 corrected, :mod:`needle_gym.filters.sage_husa`) or
  ``"vb"`` (variational Bayes, Särkkä & Nummenmaa 2009, :mod:`needle_gym.filters.robust`);
* ``gate``, ``weighting``: the outlier-robust update (NIS gate, Huber / Student-t weights,
  :mod:`needle_gym.filters.robust`).

Sigma-point parameters (:mod:`needle_gym.filters.sigma_points`): ``alpha``, ``beta``, ``kappa`` (the paper's eta),
``rho``, ``spread``. Defaults are the paper's: ``alpha = 1, beta = 1, kappa = 0`` (so ``lambda = 0``,
``Wm_0 = 0``, ``Wc_0 = beta``), ``c = 2``; ``b = 0.97`` (inside the paper's range, MODEL.md C15).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields

import numpy as np

from .adaptive import ADAPTIVE_KINDS, INFLATIONS, TIMINGS
from .linalg import check_method
from .robust import check_robust_options
from .sage_husa import DEFAULT_B, GUARDS
from .sigma_points import SPREADS

__all__ = [
    "SigmaPointConfig", "SQRT_METHODS", "NOISE_ESTIMATORS", "ON_FAILURE", "config_field_names", "make_config",
]

SQRT_METHODS = ("cholesky", "svd")
NOISE_ESTIMATORS = (None, "sage-husa", "vb")
ON_FAILURE = ("raise", "mark")


def _choice(name, value, allowed):
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {name}={value!r}")


def _finite(name, value, cond=None, what=""):
    try:
        ok = not isinstance(value, (bool, np.bool_)) and math.isfinite(value)  # (a bool is not a number here)
    except TypeError:
        ok = False
    if not ok or (cond is not None and not cond(value)):
        raise ValueError(f"{name} must be a finite number{what}, got {name}={value!r}")


@dataclass(frozen=True, eq=False)
class SigmaPointConfig:
    """Options of :class:`needle_gym.filters.SigmaPointFilter` (all keyword overrides of the constructor).

    Attributes
    ----------
    sqrt : ``"cholesky"`` | ``"svd"``.
    alpha, beta, kappa : Merwe's scaled-point parameters (``kappa`` is the paper's eta). Paper: 1, 1, 0.
    rho : extra spread factor (``spread="consistent"``, default 1) or the paper's literal factor in place of
        ``sqrt(n + lambda)`` (``spread="literal"``, default 1.22). ``None``: the default for ``spread``.
    spread : ``"consistent"`` | ``"literal"``.
    adaptive : ``None`` | ``"two-segment"`` | ``"three-segment"``.
    c : threshold of the two-segment factor, and ``c0`` of the three-segment factor (paper: 2.0).
    c1 : upper threshold of the three-segment factor (default 4.5, must exceed ``c``).
    factor_min : floor of the adaptive factor (default 0.01, i.e. at most 100-fold inflation).
    timing : ``"paper"`` (alpha_k from step k used at k+1) | ``"yang"`` (used at step k).
    inflation : ``"yang"`` (spread / alpha) | ``"paper"`` (spread / sqrt(alpha), eqs. 31-33).
    noise : ``None`` | ``"sage-husa"`` | ``"vb"``.
    b : Sage-Husa fading factor, ``0 < b < 1`` (paper's range 0.95-0.99; default 0.97).
    estimate_mean : also estimate the measurement-noise mean ``r`` (default False; Sage-Husa only).
    guard : ``"clamp"`` | ``"fallback"`` (keeps R positive, :mod:`needle_gym.filters.sage_husa`).
    R_min, R_max : bounds for the guard: ``None`` (``0.01 R0`` / ``100 R0``), a variance (times identity),
        or an array ``(p, p)`` / ``(B, p, p)``; ``R_min <= R_max`` (Sage-Husa only: ``estimate_mean``, ``R_min``
        or ``R_max`` with another ``noise`` is an error, as it would change nothing).
    gate : ``None`` (off) or a probability in (0, 1): rows with ``NIS > chi2.ppf(gate, p)`` are not updated.
    weighting : ``None`` | ``"huber"`` | ``"student-t"``: robust weight ``w`` per row, the update uses ``R / w``.
    huber_k : Huber threshold on ``sqrt(NIS)`` (default 2.0). dof : Student-t degrees of freedom (default 4.0).
    vb_forgetting : VB forgetting factor ``rho`` in (0, 1] (default 0.98). vb_iterations : fixed-point iterations
        per update (default 3). vb_strength : prior ``alpha_0`` (default None: ``1 / (2 (1 - rho))``).
    on_failure : ``"raise"`` (raise :class:`needle_gym.filters.CholeskyError` /
    :class:`needle_gym.filters.NonFiniteError`) or
        ``"mark"`` (set ``diverged`` for those rows, freeze their state, carry on with the others).
    kernel : ``"auto"`` | ``"lapack"`` | ``"vectorized"`` - the small-matrix kernels of
    :mod:`needle_gym.filters.linalg`.
    """

    sqrt: str = "cholesky"
    alpha: float = 1.0
    beta: float = 1.0
    kappa: float = 0.0
    rho: float | None = None
    spread: str = "consistent"
    adaptive: str | None = None
    c: float = 2.0
    c1: float = 4.5
    factor_min: float = 0.01
    timing: str = "paper"
    inflation: str = "yang"
    noise: str | None = None
    b: float = DEFAULT_B
    estimate_mean: bool = False
    guard: str = "clamp"
    R_min: object = None
    R_max: object = None
    on_failure: str = "raise"
    kernel: str = "auto"
    gate: float | None = None
    weighting: str | None = None
    huber_k: float = 2.0
    dof: float = 4.0
    vb_forgetting: float = 0.98
    vb_iterations: int = 3
    vb_strength: float | None = None

    def __post_init__(self):
        _choice("sqrt", self.sqrt, SQRT_METHODS)
        _choice("spread", self.spread, SPREADS)
        _choice("adaptive", self.adaptive, ADAPTIVE_KINDS)
        _choice("timing", self.timing, TIMINGS)
        _choice("inflation", self.inflation, INFLATIONS)
        _choice("noise", self.noise, NOISE_ESTIMATORS)
        _choice("guard", self.guard, GUARDS)
        _choice("on_failure", self.on_failure, ON_FAILURE)
        check_method(self.kernel)
        _finite("alpha", self.alpha, lambda v: v > 0, " > 0")
        _finite("beta", self.beta)
        _finite("kappa", self.kappa)
        if self.rho is not None:
            _finite("rho", self.rho, lambda v: v > 0, " > 0")
        _finite("c", self.c, lambda v: v > 0, " > 0 (the paper uses 1 < c < 2.5)")
        _finite("c1", self.c1)
        if self.adaptive == "three-segment" and not self.c1 > self.c:
            raise ValueError(f"c1 must exceed c for the three-segment factor, got c={self.c!r}, c1={self.c1!r}")
        _finite("factor_min", self.factor_min, lambda v: 0 < v <= 1, " in (0, 1]")
        _finite("b", self.b, lambda v: 0 < v < 1, " in (0, 1) (the paper's range is 0.95 < b < 0.99)")
        check_robust_options(gate=self.gate, weighting=self.weighting, huber_k=self.huber_k, dof=self.dof,
                             vb_forgetting=self.vb_forgetting, vb_iterations=self.vb_iterations,
                             vb_strength=self.vb_strength if self.noise == "vb" else 1.0)
        if isinstance(self.estimate_mean, np.bool_):
            object.__setattr__(self, "estimate_mean", bool(self.estimate_mean))
        if not isinstance(self.estimate_mean, bool):
            raise ValueError(f"estimate_mean must be True or False, got estimate_mean={self.estimate_mean!r}")
        # options of the Sage-Husa estimator only: given without it, they would change nothing
        given = {"estimate_mean": self.estimate_mean, "R_min": self.R_min is not None, "R_max": self.R_max is not None}
        unused = [k for k, v in given.items() if v] if self.noise != "sage-husa" else []
        if unused:
            raise ValueError(f"option(s) {unused} apply only with noise='sage-husa', got noise={self.noise!r}")


def config_field_names() -> tuple[str, ...]:
    return tuple(f.name for f in fields(SigmaPointConfig))


def make_config(config: SigmaPointConfig | None = None, **options) -> SigmaPointConfig:
    """A :class:`SigmaPointConfig` from ``config`` (default: all defaults) with keyword overrides."""
    cfg = SigmaPointConfig() if config is None else config
    if not isinstance(cfg, SigmaPointConfig):
        raise ValueError(f"config must be a SigmaPointConfig, got {type(cfg).__name__}")
    unknown = sorted(set(options) - set(config_field_names()))
    if unknown:
        raise ValueError(f"unknown option(s) {unknown}; allowed: {list(config_field_names())}")
    return dataclasses.replace(cfg, **options) if options else cfg
