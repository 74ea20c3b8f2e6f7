"""A bank of filters over a grid of curvatures: the near-exact posterior of ``k'`` (MODEL.md §3.1, O17).

:func:`curvature_bank` returns a filter factory for ``estimate_curvature=True`` (``gym.make(...,
filter=curvature_bank(), estimate_curvature=True)``, ``rollout``, ``filter_offline``): for each run, ``n_models``
filters of the augmented model ``[x, beta, gamma, log k']``, each with ``log k'`` fixed at one point of a grid
(variance 0, no random walk), weighted by their likelihoods (:class:`needle_gym.filters.MultipleModelEstimator`). The
grid spans the prior ``log k' ~ N(m, s^2)`` of the env's filter over ``m +/- half_width s`` with equally spaced points
and prior weights ``N(theta_m; m, s^2)``. Its estimate is the mixture: ``x`` the posterior mean of the state (``log k'``
included, so ``k_hat = exp(E[log k'])`` like the Gaussian filters'), ``P`` the mixture's covariance.

For a linear-Gaussian model such a bank is the exact posterior over the grid; here each member is a sigma-point
filter of a model whose only strongly nonlinear parameter is held fixed, so the bank takes the one approximation
the augmented UKF makes in ``log k'`` out (the rest of the state is as nonlinear as before). It is a yardstick
for the augmented filter, not a preset: it costs ``n_models`` filters per run. Like any factory that is a closure,
it runs in-process (single env, the native vector env, the studies), not in the subprocesses of an async vector env.
"""

from __future__ import annotations

import numpy as np

from needle_gym.filters import MultipleModelEstimator, list_filters, make_filter
from needle_gym.filters.validation import as_rows

__all__ = ["curvature_bank", "MEMBERS"]

#: the presets a bank can be made of: sigma-point filters whose likelihood is the predictive density
MEMBERS = tuple(f for f in ("ukf", "svd-ukf") if f in list_filters())


def _check(n_models, half_width, filter):
    if isinstance(n_models, bool) or not isinstance(n_models, (int, np.integer)) or n_models < 2:
        raise ValueError(f"n_models must be an int >= 2 (grid points), got n_models={n_models!r}")
    number = isinstance(half_width, (int, float)) and not isinstance(half_width, bool)
    if not (number and np.isfinite(half_width) and half_width > 0):
        raise ValueError(f"half_width must be a finite number > 0 (prior sd), got half_width={half_width!r}")
    if filter not in MEMBERS:
        raise ValueError(f"filter must be a sigma-point preset with a fixed R and no adaptation, one of {MEMBERS} "
                         "(needle_gym.filters.MultipleModelEstimator weighs by the predictive likelihood), "
                         f"got filter={filter!r}")


def curvature_bank(n_models: int = 41, half_width: float = 3.0, filter: str = "svd-ukf"):
    """The factory ``(fx, hx, x0, P0, Q, R, **options) -> bank`` (module docstring) for ``estimate_curvature``.

    ``n_models`` grid points over ``+/- half_width`` prior sd of ``log k'``; each member is the preset
    ``filter`` (:data:`MEMBERS`; default ``"svd-ukf"``: its eigen square root takes the zero variance of the held
    ``log k'``; the presets with a gate, robust weights, an estimated R or an adaptive factor are refused, their
    likelihood is not the predictive density). ``options`` go to every member
    (default ``on_failure="mark"``: a member that fails gets weight 0).
    """
    _check(n_models, half_width, filter)
    offsets = np.linspace(-half_width, half_width, int(n_models))

    def factory(*, fx, hx, x0, P0, Q, R, **options):
        x0 = np.asarray(x0, dtype=np.float64)
        P0 = np.asarray(P0, dtype=np.float64)
        if x0.ndim != 2 or x0.shape[1] != 4 or P0.shape != (4, 4):
            raise ValueError(f"curvature_bank needs estimate_curvature=True (x0 (B, 4), P0 (4, 4)), got x0 "
                             f"{x0.shape}, P0 {P0.shape}")
        Q = np.array(Q, dtype=np.float64)
        Q[3, :] = Q[:, 3] = 0.0
        xs, Ps, lp = _hypotheses(x0, P0, offsets)
        options.setdefault("on_failure", "mark")
        member = make_filter(filter, fx, hx, xs, Ps, Q, R, **options)
        return _Bank(member, offsets, lp)

    return factory


def _hypotheses(x0, P0, offsets):
    """Per run ``(r, 4)`` of the prior ``N(x0, P0)``: the members' ``(r M, 4)`` starts, ``(r M, 4, 4)``
    covariances (``log k'`` on the grid, its variance and correlations 0) and the log prior weights ``(r, M)``."""
    M = offsets.size
    sd = np.sqrt(P0[3, 3])
    xs = np.repeat(x0, M, axis=0)
    xs[:, 3] = (x0[:, 3:4] + sd * offsets).ravel()
    P = P0.copy()
    P[3, :] = P[:, 3] = 0.0
    Ps = np.broadcast_to(P, (xs.shape[0], 4, 4)).copy()
    lp = np.broadcast_to(-0.5 * offsets**2, (x0.shape[0], M))
    return xs, Ps, lp


class _Bank(MultipleModelEstimator):
    """:class:`needle_gym.filters.MultipleModelEstimator` on a curvature grid, with the env's ``reset_rows(rows, x0,
    P0)``:
    the runs restart from the grid of that prior."""

    def __init__(self, member, offsets, log_prior):
        super().__init__(member, offsets.size, log_prior)
        self.offsets = offsets

    def reset_rows(self, rows, x0, P0) -> None:
        runs = as_rows(rows, self.batch_size)
        x0 = np.broadcast_to(np.asarray(x0, dtype=np.float64), (runs.size, 4))
        xs, Ps, lp = _hypotheses(x0, np.asarray(P0, dtype=np.float64), self.offsets)
        self.reset_runs(runs, xs, Ps, lp)
