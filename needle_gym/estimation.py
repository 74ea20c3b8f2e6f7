"""The seam between the plant and the filters: a batched filter running inside the env (``obs_mode="estimate"``).

The filter is told only what a clinician would know: the scenario's NOMINAL curvature (its process model is
:func:`needle_gym.filter_model.needle_models` with ``kappa = scenario.kappa``), the NOMINAL measurement-noise
variance ``scenario.noise.variance``, and the prior of the start state (mean ``scenario.start``, covariance
``P0`` of :func:`~needle_gym.filter_model.default_filter_setup` plus ``diag(scenario.start_std^2)``); never the
true curvature or the true noise. At each env step it predicts with the applied rotation speed and updates with
the new frame (no update on a dropped frame). A new episode resets the rows of its envs to the prior.

``filter_options`` (all optional): ``Q``, ``P0`` (override the defaults), ``Q_scale``, ``P0_scale`` (multiply
them), ``x0_offset`` (added to the prior mean: a biased initial estimate), and any keyword option of
:func:`filters.make_filter` (``rho``, ``spread``, ``timing``, ``b``, ...). Filter rows that fail (a Cholesky
failure, a non-finite estimate) are marked diverged and frozen (``on_failure="mark"``), never raised, so one bad
episode cannot stop a batch; ``diverged`` tells which.

A sigma-point preset gets ``single_kernel=`` :func:`needle_gym.filter_kernel.needle_float_kernel`, which a single
env's filter (``B = 1``) runs on (Python floats, same equations); a batch declines it and runs the batched code.
``filter_options={"single_kernel": None}`` runs the batched code for one env too.
"""

from __future__ import annotations

import numpy as np

from controllers.observation import observation_bounds, observation_names

__all__ = ["EnvEstimator", "make_env_estimator", "filter_prior"]

_OPTION_KEYS = ("Q", "P0", "Q_scale", "P0_scale", "x0_offset")
#: observation bounds of the estimate and its standard deviations (the one layout: controllers.observation)
_LOW, _HIGH = observation_bounds(observation_names("estimate", include_cov=True)[:6])
_X_HI, _A_HI = float(_HIGH[0]), float(_HIGH[1])  # the same bounds as floats


def filter_prior(config, options: dict | None = None):
    """``(x0 (3,), P0 (3, 3), Q (3, 3), R (1, 1), overrides)`` of the env's filter for ``config``."""
    from .filter_model import default_filter_setup

    opts = dict(options or {})
    sc = config.scenario
    setup = default_filter_setup(sc.noise.variance)
    Q = np.asarray(opts.pop("Q", setup["Q"]), dtype=np.float64) * float(opts.pop("Q_scale", 1.0))
    P0 = np.asarray(opts.pop("P0", setup["P0"] + np.diag(np.square(sc.start_std))), dtype=np.float64)
    P0 = P0 * float(opts.pop("P0_scale", 1.0))
    x0 = np.asarray(sc.start, dtype=np.float64) + np.asarray(opts.pop("x0_offset", (0.0, 0.0, 0.0)), dtype=float)
    if x0.shape != (3,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0_offset must be 3 finite numbers [x, beta, gamma], got {x0 - np.asarray(sc.start)!r}")
    return x0, P0, Q, sc.noise.R, opts  # R: the sensor's nominal covariance (needle_gym.sensor)


class EnvEstimator:
    """``batch_size`` filters of one kind for the envs of a (vector) env, with per-env resets."""

    def __init__(self, filter, config, batch_size: int, options: dict | None = None):
        import filters

        from .filter_kernel import needle_float_kernel
        from .filter_model import needle_models

        self.config = config
        self.x0, self.P0, Q, R, overrides = filter_prior(config, options)
        fx, hx = needle_models(dt=config.dt, kappa=config.scenario.kappa)
        x0 = np.tile(self.x0, (batch_size, 1))
        if isinstance(filter, str):
            if filter not in filters.list_filters():
                raise ValueError(f"filter must be one of {filters.list_filters()} or a factory, got filter={filter!r}")
            overrides.setdefault("on_failure", "mark")
            if filter != "ekf":  # one env, one filter: the float kernel (it declines where it does not apply)
                overrides.setdefault("single_kernel", needle_float_kernel)
            self.name = filter
            self.filter = filters.make_filter(filter, fx, hx, x0, self.P0, Q, R, **overrides)
        elif callable(filter):
            self.name = getattr(filter, "__name__", repr(filter))
            self.filter = filter(fx=fx, hx=hx, x0=x0, P0=self.P0, Q=Q, R=R, **overrides)
        else:
            raise ValueError(
                f"filter must be a preset name in {filters.list_filters()} or a factory "
                f"(fx, hx, x0, P0, Q, R, **options) -> filter, got filter={filter!r}"
            )
        self.batch_size = batch_size

    # the model callables are closures: pickle without them and rebuild them (subprocess vector envs)
    def __getstate__(self):
        import copy

        state = dict(self.__dict__)
        f = copy.copy(self.filter)
        f.fx = f.hx = None
        state["filter"] = f
        return state

    def __setstate__(self, state):
        from .filter_model import needle_models

        self.__dict__.update(state)
        self.filter.fx, self.filter.hx = needle_models(dt=self.config.dt, kappa=self.config.scenario.kappa)

    @property
    def x(self) -> np.ndarray:
        return self.filter.x

    @property
    def P(self) -> np.ndarray:
        return self.filter.P

    @property
    def diverged(self) -> np.ndarray:
        return getattr(self.filter, "diverged", np.zeros(self.batch_size, dtype=bool))

    def reset_rows(self, idx) -> None:
        """Rows ``idx`` start a new episode from the prior (the frame at t = 0 is not used: it carries no more
        than the prior's x variance R0 already says)."""
        self.filter.reset_rows(idx, self.x0, self.P0)

    def step(self, y, u) -> None:
        """Predict with rotation speeds ``u`` (B,) rad/s, update with frames ``y`` (B,) mm (NaN: no update).

        A single env passes Python floats, which its filter's single kernel takes without making arrays."""
        if self.batch_size == 1 and isinstance(y, float):
            self.filter.step(y, u)
        else:
            self.filter.step(np.reshape(y, (self.batch_size, 1)), np.reshape(u, (self.batch_size, 1)))

    def observation(self, include_cov: bool) -> np.ndarray:
        """``(B, 3)`` estimates, or ``(B, 6)`` with the standard deviations, clipped to the observation bounds."""
        x = self.filter.x
        if include_cov:
            sd = np.sqrt(np.maximum(np.diagonal(self.filter.P, axis1=1, axis2=2), 0.0))
            out = np.concatenate([x, sd], axis=1)
            return np.minimum(np.maximum(out, _LOW), _HIGH)  # np.clip's result, without its Python wrapper
        return np.minimum(np.maximum(x, _LOW[:3]), _HIGH[:3])

    def observation_row(self, include_cov: bool) -> list:
        """Row 0 of :meth:`observation` as Python floats (the single env, without NumPy's small-array calls)."""
        if include_cov:
            return self.observation(True)[0].tolist()
        x0, x1, x2 = self.filter.x[0].tolist()
        hi, pi = _X_HI, _A_HI
        return [-hi if x0 < -hi else hi if x0 > hi else x0, -pi if x1 < -pi else pi if x1 > pi else x1,
                -pi if x2 < -pi else pi if x2 > pi else x2]


def make_env_estimator(filter, config, batch_size: int, options: dict | None = None) -> EnvEstimator:
    """The env's filter: ``filter`` is a preset name of :func:`filters.list_filters` or a factory."""
    return EnvEstimator(filter, config, batch_size, options)
