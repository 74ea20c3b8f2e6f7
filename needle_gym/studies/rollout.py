"""Batched closed-loop rollouts: one vector env of ``n_runs`` needles, a controller, optionally a filter.

``rollout`` runs a controller for a whole episode on ``n_runs`` seeds at once and records, per step, the true
state, the measurement, the applied rotation speed, the true curvature and (with a filter in the loop) the
estimate and its covariance diagonal. Run i uses the draws of a single env reset with ``seed + i``, so two
rollouts with the same ``seed`` see the same curvature offsets and noise whatever their controller or filter.

``filter_offline`` runs a filter on a recorded rollout (the estimation study of the paper: every filter sees
the same trajectory and the same measurements).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from needle_gym.envs.vector import NeedleSteeringVectorEnv
from needle_gym.estimation.estimator import make_env_estimator
from needle_gym.plant.step import PlantConfig
from needle_gym.studies.consistency import ConsistencyRecorder
from needle_gym.studies.executor import progress_bar

__all__ = ["Rollout", "rollout", "filter_offline", "curvature_invalid", "refuse_episode_cut"]


def refuse_episode_cut(who: str, env_kwargs: dict) -> None:
    """``ValueError`` for ``max_episode_steps`` in ``env_kwargs``: ``who`` records one whole episode per run, and
    an episode cut short would autoreset and carry on in the same record (the horizon is ``max_time``)."""
    if env_kwargs.get("max_episode_steps") is not None:
        raise ValueError(f"{who} runs one whole episode per run: max_episode_steps would cut it and start another "
                         f"in the same record; set the horizon with max_time (s), got "
                         f"max_episode_steps={env_kwargs['max_episode_steps']!r}")


def curvature_invalid(k_hat) -> np.ndarray:
    """Where a curvature estimate is not a finite number > 0 (a curvature state that diverged or ran off): the
    runs a study counts as failed, and where certainty equivalence gives the controller the nominal k."""
    return ~(np.isfinite(k_hat) & (k_hat > 0))


@dataclass
class Rollout:
    """What a batched rollout recorded; axis 0 is the run, axis 1 the step ``k = 0 .. T`` (t = k dt).

    Attributes:
        config: the plant configuration (scenario, dt, u_max, ...).
        seed: run i used seed ``seed + i``.
        state: true ``[x, beta, gamma]``, ``(R, T+1, 3)``.
        depth: true insertion depth z (mm), ``(R, T+1)``; ``lateral``: true y (mm), ``(R, T+1)``.
        x_ref: reference, ``(R, T+1)``.
        measurement: ultrasound y (NaN when dropped), ``(R, T+1)``.
        u: applied rotation speed over step k -> k+1 (rad/s), ``(R, T)``; ``curvature``: true k', ``(R, T)``.
        estimate, estimate_var: the in-loop filter's posterior mean and covariance diagonal ``(R, T+1, 3)``
            (None for true-state feedback).
        alive: ``(R, T+1)``, False from the step after the run terminated.
        terminated: ``(R,)`` the run left the safe region.
        curvature_estimate, curvature_estimate_sd: with ``estimate_curvature``, the filter's ``k_hat`` and its sd
            (1/mm), ``(R, T+1)`` (else None).
        curvature_fallback: with ``curvature_feedback`` and a filter, ``(R,)``: the runs whose curvature estimate
            was ever not a finite number > 0 (a diverged filter); the controller got the scenario's nominal k there.
        filter_failed: with a filter in the loop, ``(R,)``: the runs whose filter failed at some step — a row it
            marked ``diverged`` (and froze: its estimate stays finite), an estimate that is not finite or, with
            ``estimate_curvature``, a ``k_hat`` that is not a finite number > 0 (:func:`curvature_invalid`); the
            rule :func:`filter_offline` applies to its ``diverged`` (None for true-state feedback).
        nees, nis: the in-loop filter's NEES and NIS per run and step ``(R, T+1)`` (NaN at k = 0 and where
            undefined; :mod:`~needle_gym.studies.consistency`), their dof ``nees_dof``/``nis_dof`` (None for
            true-state feedback).
    """

    config: PlantConfig
    seed: int
    state: np.ndarray
    depth: np.ndarray
    lateral: np.ndarray
    x_ref: np.ndarray
    measurement: np.ndarray
    u: np.ndarray
    curvature: np.ndarray
    estimate: np.ndarray | None
    estimate_var: np.ndarray | None
    alive: np.ndarray
    terminated: np.ndarray
    curvature_estimate: np.ndarray | None = None
    curvature_estimate_sd: np.ndarray | None = None
    curvature_fallback: np.ndarray | None = None
    nees: np.ndarray | None = None
    nis: np.ndarray | None = None
    nees_dof: int | None = None
    nis_dof: int | None = None
    filter_failed: np.ndarray | None = None

    @property
    def dt(self) -> float:
        return self.config.dt

    def head(self, n: int) -> Rollout:
        """The first ``n`` runs (identical to a rollout of ``n`` runs with the same seed)."""
        if n > self.state.shape[0]:
            raise ValueError(f"n must be <= {self.state.shape[0]} runs, got n={n}")
        cut = {k: (v[:n] if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}
        return Rollout(**cut)

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.state.shape[1]) * self.config.dt


def _policy_action(controller, obs, states, t, u_max, curvature=None):
    if getattr(controller, "uses_observations", False):
        return np.clip(np.asarray(controller.act(obs), dtype=np.float64).reshape(-1), -1.0, 1.0)
    u = controller(states, t) if curvature is None else controller(states, t, curvature=curvature)
    u = np.asarray(u, dtype=np.float64).reshape(-1)
    return np.clip(u / u_max, -1.0, 1.0)


def rollout(
    controller,
    *,
    scenario="paper-table3",
    n_runs: int = 100,
    seed: int = 0,
    filter=None,
    filter_options: dict | None = None,
    reference="regulate",
    progress: bool = False,
    estimate_curvature: bool = False,
    curvature_feedback: bool = False,
    **env_kwargs,
) -> Rollout:
    """Run ``controller`` on ``n_runs`` needles for one episode each.

    ``controller(states, t) -> u`` (rad/s) gets the true state when ``filter`` is None (oracle feedback), else
    the estimate of the filter preset/object ``filter`` running in the loop. An object with
    ``uses_observations = True`` gets the env's observations instead (``act(obs) -> normalised action``), with
    the env built from ``controller.env_kwargs`` plus ``env_kwargs``. ``env_kwargs`` go to the vector env
    (``max_time``, ``u_max``, ...).

    ``estimate_curvature=True`` (needs a ``filter``): the filter also estimates ``k'`` (MODEL.md §3.1), recorded in
    ``curvature_estimate``/``curvature_estimate_sd``. ``curvature_feedback=True``: the controller is called as
    ``controller(states, t, curvature=k)`` with a curvature ``(R,)`` of the same kind as its states. With a filter
    (needs ``estimate_curvature``) it is certainty equivalence: the filter's ``k_hat`` of that step. Without
    one it is the oracle of a known curvature: the plant's true ``k'`` of the last period (``info["curvature"]``;
    at the first step, before the plant has drawn one, the nominal ``k``). A controller whose attribute
    ``uses_curvature`` is True (e.g. the stack of :func:`needle_gym.recommended`) gets it as if
    ``curvature_feedback=True`` had been passed.
    """
    curvature_feedback = bool(curvature_feedback or getattr(controller, "uses_curvature", False))
    _check_feedback(controller, filter, estimate_curvature, curvature_feedback)
    env = _rollout_env(controller, n_runs, scenario, reference, filter, filter_options, estimate_curvature,
                       env_kwargs)
    cfg = env.config
    steps = cfg.max_steps
    obs, info = env.reset(seed=seed)
    if hasattr(controller, "reset"):
        controller.reset(n_runs)
    rec = _Record(n_runs, steps, env.estimator is not None, estimate_curvature)
    rec.record(0, info)
    bar = progress_bar(progress, total=steps, desc=f"rollout {cfg.scenario.name} x{n_runs}", leave=False)
    for k in range(steps):
        states = info["estimate"] if rec.in_loop else info["state"]
        k_hat = rec.curvature_input(info, cfg.scenario.kappa) if curvature_feedback else None
        a = _policy_action(controller, obs, states, info["t"], cfg.u_max, k_hat).astype(np.float32)
        obs, _, term, trunc, info = env.step(a[:, None])
        rec.after_step(k, info, a.astype(np.float64) * cfg.u_max, term, env.estimator)  # u: what the env applied
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return rec.rollout(cfg, seed, curvature_feedback)


def _check_feedback(controller, filter, estimate_curvature: bool, curvature_feedback: bool) -> None:
    if curvature_feedback and filter is not None and not estimate_curvature:
        raise ValueError("curvature_feedback=True with a filter needs estimate_curvature=True: the controller is "
                         "given the filter's curvature estimate (without a filter: the true curvature)")
    if estimate_curvature and filter is None:
        raise ValueError("estimate_curvature=True needs a filter (filter=None is true-state feedback)")
    if curvature_feedback and getattr(controller, "uses_observations", False):
        raise ValueError("curvature_feedback=True needs a controller(states, t, curvature=...); this controller "
                         "acts on observations (with estimate_curvature they hold kappa_hat)")


def _rollout_env(controller, n_runs, scenario, reference, filter, filter_options, estimate_curvature, env_kwargs):
    """The vector env of a rollout: the controller's ``env_kwargs``, then the caller's, the filter's settings."""
    kwargs = dict(getattr(controller, "env_kwargs", {}) or {})
    kwargs.update(env_kwargs)
    refuse_episode_cut("rollout", kwargs)
    if estimate_curvature:
        kwargs["estimate_curvature"] = True
    if filter is not None:
        kwargs.setdefault("obs_mode", "estimate")
        kwargs["filter"] = filter
        kwargs["filter_options"] = filter_options
    else:
        kwargs.setdefault("obs_mode", "state")
    return NeedleSteeringVectorEnv(n_runs, scenario=scenario, reference=reference, **kwargs)


class _Record:
    """What a rollout records, step by step: the arrays of :class:`Rollout`, the runs alive and terminated, the
    consistency statistics, the filter failures and the rows given the nominal curvature instead of ``k_hat``."""

    def __init__(self, R: int, steps: int, in_loop: bool, estimate_curvature: bool):
        e = np.empty
        self.rec = dict(state=e((R, steps + 1, 3)), depth=e((R, steps + 1)), lateral=e((R, steps + 1)),
                        x_ref=e((R, steps + 1)), measurement=e((R, steps + 1)), u=e((R, steps)),
                        curvature=e((R, steps)))
        self.in_loop, self.estimate_curvature = in_loop, estimate_curvature
        if in_loop:
            self.rec["estimate"], self.rec["estimate_var"] = e((R, steps + 1, 3)), e((R, steps + 1, 3))
        if estimate_curvature:
            self.rec["curvature_estimate"], self.rec["curvature_estimate_sd"] = e((R, steps + 1)), e((R, steps + 1))
        self.alive = np.ones((R, steps + 1), dtype=bool)
        self.terminated = np.zeros(R, dtype=bool)
        self.cons = ConsistencyRecorder(R, steps + 1) if in_loop else None
        self.fallback = np.zeros(R, dtype=bool)
        self.failed = np.zeros(R, dtype=bool) if in_loop else None

    def record(self, k: int, info: dict) -> None:
        rec = self.rec
        rec["state"][:, k] = info["state"]
        rec["depth"][:, k] = info["full_state"][:, 2]
        rec["lateral"][:, k] = info["full_state"][:, 1]
        rec["x_ref"][:, k] = info["x_ref"]
        rec["measurement"][:, k] = np.where(info["measurement_fresh"], info["measurement"], np.nan)  # NaN: dropped
        if self.in_loop:
            rec["estimate"][:, k] = info["estimate"]
            rec["estimate_var"][:, k] = np.diagonal(info["estimate_cov"], axis1=1, axis2=2)
        if self.estimate_curvature:
            rec["curvature_estimate"][:, k] = info["curvature_estimate"]
            rec["curvature_estimate_sd"][:, k] = info["curvature_estimate_sd"]

    def curvature_input(self, info: dict, nominal: float) -> np.ndarray:
        """The curvature fed to the controller: the filter's ``k_hat`` (a diverged row's may be NaN or 0: it gets
        the nominal), or without a filter the oracle's true ``k'`` of the last period (a copy: the env's array)."""
        if not self.in_loop:
            return np.array(info["curvature"], dtype=np.float64)
        k_hat = info["curvature_estimate"]
        bad = curvature_invalid(k_hat)
        if bad.any():
            self.fallback |= bad
            k_hat = np.where(bad, nominal, k_hat)
        return k_hat

    def after_step(self, k: int, info: dict, u: np.ndarray, term: np.ndarray, estimator) -> None:
        self.rec["u"][:, k] = u
        self.rec["curvature"][:, k] = info["curvature"]
        self.record(k + 1, info)
        if self.cons is not None:
            self.cons.record_estimator(k + 1, info["state"], info["curvature"], estimator)
        if self.in_loop:  # before an autoreset clears the row's mark (a run that terminates has failed anyway)
            self.failed |= estimator.diverged
        self.alive[:, k + 1] = self.alive[:, k] & ~self.terminated
        self.terminated |= term

    def rollout(self, cfg, seed: int, curvature_feedback: bool) -> Rollout:
        rec = self.rec
        if curvature_feedback and self.in_loop:
            rec["curvature_fallback"] = self.fallback
        if self.cons is not None:
            rec.update(nees=self.cons.nees, nis=self.cons.nis, nees_dof=self.cons.dim_x, nis_dof=self.cons.dim_z)
        if self.in_loop:
            failed = self.failed | ~np.all(np.isfinite(rec["estimate"]), axis=(1, 2))
            if self.estimate_curvature:
                failed |= curvature_invalid(rec["curvature_estimate"]).any(axis=1)
            rec["filter_failed"] = failed
        return Rollout(config=cfg, seed=seed, estimate=rec.pop("estimate", None),
                       estimate_var=rec.pop("estimate_var", None), alive=self.alive, terminated=self.terminated,
                       **rec)


def filter_offline(ro: Rollout, filter, filter_options: dict | None = None, *, estimate_curvature: bool = False,
                   recorder: ConsistencyRecorder | None = None, before_step=None):
    """Run a filter preset/object over the recorded measurements and inputs of ``ro``.

    Exactly what the env does in ``obs_mode="estimate"``: the filter starts from the scenario's nominal prior,
    ignores the frame at t = 0 (the prior already knows x to R0), then for each step predicts with the applied
    ``u`` and updates with the next measurement (no update on a dropped frame). Returns
    ``(estimate, estimate_var, diverged)`` with shapes ``(R, T+1, 3)``, ``(R, T+1, 3)``, ``(R,)``; with
    ``estimate_curvature=True`` (the filter also estimates ``k'``, MODEL.md §3.1) also ``curvature_estimate`` and
    ``curvature_estimate_sd`` (1/mm), ``(R, T+1)`` each: a 5-tuple.
    A ``recorder`` (``ConsistencyRecorder(R, T+1)``) gets the NEES and NIS of every step. ``before_step(k, est)``,
    if given, is called before the step that takes the frame ``k`` (``k = 1 .. T``) with the env estimator ``est``
    (e.g. to tell its filter another ``R`` from some frame on: ``scripts/noise_jump_bound.py``).
    """
    R, T1 = ro.measurement.shape
    est = make_env_estimator(filter, ro.config, R, filter_options, estimate_curvature=estimate_curvature)
    x = np.empty((R, T1, 3))
    var = np.empty((R, T1, 3))
    kc = np.empty((2, R, T1)) if estimate_curvature else None
    est.reset_rows(np.arange(R))
    x[:, 0], var[:, 0] = est.x, np.diagonal(est.P, axis1=1, axis2=2)
    if kc is not None:
        kc[:, :, 0] = est.curvature_estimate, est.curvature_estimate_sd
    for k in range(T1 - 1):
        if before_step is not None:
            before_step(k + 1, est)
        est.step(ro.measurement[:, k + 1], ro.u[:, k])
        x[:, k + 1], var[:, k + 1] = est.x, np.diagonal(est.P, axis1=1, axis2=2)
        if kc is not None:
            kc[:, :, k + 1] = est.curvature_estimate, est.curvature_estimate_sd
        if recorder is not None:
            recorder.record_estimator(k + 1, ro.state[:, k + 1], ro.curvature[:, k], est)
    diverged = ~np.all(np.isfinite(x), axis=(1, 2)) | est.diverged
    if kc is not None:
        return x, var, diverged | curvature_invalid(kc[0]).any(axis=1), kc[0], kc[1]
    return x, var, diverged


