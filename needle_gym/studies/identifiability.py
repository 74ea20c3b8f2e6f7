"""How well the curvature CAN be known along a given trajectory: the Cramér-Rao bound of ``log k'`` (MODEL.md
§3.1, O17).

The reduced needle model with the curvature as a state (:func:`needle_gym.estimation.model.needle_models`,
``estimate_curvature=True``) is deterministic when the curvature is constant and the plant has no process noise
(the ``curvature-unknown`` and ``k'/k`` scenarios). The frames of one run are then ``y_k = x_k(theta) + v_k``,
``theta = [x_0, beta_0, gamma_0, log k']``, ``v_k ~ N(0, R)``, with the inputs ``u_k`` the run applied. With the
filter's Gaussian prior ``N(theta_hat_0, P0)`` on ``theta``, the information about ``theta`` after ``k`` frames is

    J_k = P0^{-1} + sum_{j <= k} H_j^T R^{-1} H_j,     H_j = d x_j / d theta (at the true theta),

and ``[J_k^{-1}]_{log k', log k'}`` is the Cramér-Rao bound of ``log k'`` with the prior's information added (the
Bayesian information of Van Trees, *Detection, Estimation and Modulation Theory I*, 1968, §2.4, evaluated at the
true ``theta``; with ``Q = 0`` the posterior CRB of Tichavsky, Muravchik & Nehorai, IEEE TSP 46(5), 1998, on one
trajectory): the variance that an efficient estimate reaches. It bounds an estimator's mean squared error only
averaged over the prior: for one true value near the prior's mean an estimate that leans on the prior can do
better. Its recursion is that of the extended Kalman filter run with
``Q = 0`` on the noiseless frames from the true ``theta`` (the estimate then stays on the true trajectory, where
the Jacobians are taken), so :func:`curvature_crb` is :class:`needle_gym.filters.ExtendedKalmanFilter` doing exactly
that, with its central-difference Jacobians. The inputs are taken as given (the bound conditional on the recorded
``u``): a controller that turns the needle more makes ``k'`` easier to know, which is the point of computing the bound
per trajectory.
"""

from __future__ import annotations

import numpy as np

__all__ = ["curvature_crb"]


def curvature_crb(ro, *, P0: np.ndarray | None = None, variance: float | None = None) -> np.ndarray:
    """The Cramér-Rao bound of the sd of ``log k'`` after each frame, ``(R, T+1)``, along the trajectories of
    the rollout ``ro`` (:class:`~needle_gym.studies.rollout.Rollout` of a scenario with a constant true curvature
    per run): the true start ``ro.state[:, 0]`` and curvature ``ro.curvature[:, 0]``, the applied ``ro.u``, the
    prior ``P0 (4, 4)`` of ``[x, beta, gamma, log k']`` (default: the env filter's,
    :func:`needle_gym.estimation.estimator.filter_prior`) and the measurement variance ``variance`` (default: the one
    the filter is told). Entry ``[:, 0]`` is the prior's sd. Runs that ended early (left the safe region) are NaN from
    their end on; a curvature that varies within a run raises ``ValueError`` (the bound here is for a
    constant one)."""
    from needle_gym.estimation.estimator import filter_prior
    from needle_gym.estimation.model import needle_models
    from needle_gym.filters import ExtendedKalmanFilter

    R, T1 = ro.measurement.shape
    k_true = np.asarray(ro.curvature, dtype=np.float64)
    same = np.abs(k_true - k_true[:, :1]) <= 1e-12 * np.abs(k_true[:, :1])
    if not np.all(same | ~ro.alive[:, 1:]):  # (after a run's end the env has started another episode)
        raise ValueError("curvature_crb needs a constant true curvature per run (the bound of one log k'); this "
                         f"rollout's scenario {ro.config.scenario.name!r} varies it within a run")
    x0, P_prior, _, R_told, _ = filter_prior(ro.config, None, estimate_curvature=True)
    P0 = P_prior if P0 is None else np.asarray(P0, dtype=np.float64)
    if P0.shape != (4, 4) or not np.all(np.isfinite(P0)):
        raise ValueError(f"P0 must be a finite (4, 4) covariance of [x, beta, gamma, log k'], got shape {P0.shape}")
    var = float(R_told.reshape(-1)[0]) if variance is None else float(variance)
    if not (np.isfinite(var) and var > 0):
        raise ValueError(f"variance must be a finite measurement variance > 0 (mm^2), got variance={variance!r}")
    fx, hx = needle_models(ro.dt, ro.config.scenario.kappa, estimate_curvature=True)
    theta = np.concatenate([ro.state[:, 0], np.log(k_true[:, :1])], axis=1)
    ekf = ExtendedKalmanFilter(fx=fx, hx=hx, x0=theta, P0=np.broadcast_to(P0, (R, 4, 4)).copy(),
                               Q=np.zeros((4, 4)), R=np.array([[var]]))
    sd = np.full((R, T1), np.nan)
    sd[:, 0] = np.sqrt(P0[3, 3])
    for k in range(T1 - 1):
        ekf.predict(ro.u[:, k, None])
        ekf.update(hx(ekf.x))  # the noiseless frame of the estimate's own (true) trajectory: zero innovation
        sd[:, k + 1] = np.sqrt(ekf.P[:, 3, 3])
    sd[~ro.alive] = np.nan
    return sd
