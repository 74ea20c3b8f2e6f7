"""The duty-cycled "aim and spin" feedback law for the 3-D task, and a sampled arc planner that routes it past
obstacles. Both take poses and geometry as arrays with a leading batch axis and know nothing of filters.

**Aim and spin.** From the pose ``[x, y, z, alpha, beta, gamma]`` (eq. 6), look ``lookahead`` mm ahead along the
heading ``t`` (the bevel takes time to turn), fit the circular arc that leaves there along ``t`` and passes through
the aim point (:func:`needle_gym.controllers.arcs.arc_to`: curvature ``k_need``, plane normal ``n``), and

* turn the bevel toward ``n``: ``u = k_gamma wrap(gamma_des - gamma) + k cos(gamma) tan(beta)`` (the second term
  cancels eq. 6's drift of ``gamma``), clipped to ``u_max``, with ``gamma_des`` the bevel angle of ``n``
  (:func:`~needle_gym.controllers.arcs.bevel_angle`);
* set the duty cycle from the needed curvature, discounted while the bevel is off: ``d = 1 - min(1, gain
  k_need max(cos(err), 0)^2 / k_hat)`` (``k_hat``: the curvature the controller believes; ``gain`` >= 1 steers a
  little harder than the arc needs, which corrects the lag of turning the bevel).

This is the feedback of Hauser et al. 2009 and the duty-cycled look-ahead of Li, Lehocky & Riviere 2013 reduced to
one arc. **The planner** (:class:`ArcPlanner`) keeps each row's aim point: the target if the arc to it is clear of
every obstacle (inflated by ``margin``) and within ``kappa_frac`` of ``k_hat``, else the best of sampled via points
around each obstacle (rings normal to the chord tip -> target at the obstacle's centre and shifted past it,
at several clearances) whose two arcs (tip
to via point, via point to target, the second leaving with the first's end heading) are both clear and feasible,
the least curvature effort ``sum k^2 L`` first: a two-level tree of duty-cycled arcs, replanned every
``replan_every`` calls from the pose it is given (the estimate, in the env). Not the RRT of Patil et al. 2014 (that
is :mod:`needle_gym.controllers.rrt3d`, which hands the law its via points the same way): two spheres need one
detour.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from needle_gym.controllers.arcs import arc_points, arc_to, bevel_angle, normal_basis, polyline_clear, tip_frame

__all__ = ["AimAndSpin", "ArcPlanner"]


def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class AimAndSpin:
    """The feedback law of the module docstring. ``__call__(pose (N, 6), aim (N, 3), kappa_hat (N,) or float)``
    returns actions ``(N, 2)``: ``[u / u_max in [-1, 1], duty cycle in [0, 1]]``."""

    u_max: float = 3.0
    k_gamma: float = 8.0
    lookahead: float = 3.0
    gain: float = 1.5

    def __post_init__(self):
        for name, lo in (("u_max", 0.0), ("k_gamma", 0.0), ("gain", 0.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > lo):
                raise ValueError(f"{name} must be a finite number > {lo:g}, got {name}={v!r}")
        if isinstance(self.lookahead, bool) or not (math.isfinite(self.lookahead) and 0 <= self.lookahead <= 50):
            raise ValueError(f"lookahead must be a distance in [0, 50] mm, got lookahead={self.lookahead!r}")

    def __call__(self, pose, aim, kappa_hat) -> np.ndarray:
        pose = np.asarray(pose, dtype=np.float64)
        t, _, _ = tip_frame(pose[:, 3], pose[:, 4])
        p = pose[:, :3] + self.lookahead * t
        k_need, n, _, _ = arc_to(p, t, np.asarray(aim, dtype=np.float64))
        return self.steer(pose, n, k_need, kappa_hat)

    def steer(self, pose, n, k_need, kappa_hat) -> np.ndarray:
        """Actions ``(N, 2)`` that turn the bevel toward the unit normal ``n`` ``(N, 3)`` and curve with ``k_need``
        ``(N,)`` (the two bullets of the module docstring); another planner (:mod:`needle_gym.controllers.mpc3d`)
        hands its curvature vector here."""
        alpha, beta, gamma = pose[:, 3], pose[:, 4], pose[:, 5]
        _, e_a, e_b = tip_frame(alpha, beta)
        k_hat = np.broadcast_to(np.asarray(kappa_hat, dtype=np.float64), alpha.shape)
        err = _wrap(bevel_angle(n, e_a, e_b) - gamma)
        k_cmd = np.minimum(self.gain * k_need * np.maximum(np.cos(err), 0.0) ** 2, k_hat)
        duty = 1.0 - k_cmd / k_hat
        drift = k_cmd * np.cos(gamma) * np.tan(beta)
        u = np.clip(self.k_gamma * err + drift, -self.u_max, self.u_max)
        return np.stack([u / self.u_max, np.clip(duty, 0.0, 1.0)], axis=1)


@dataclass
class ArcPlanner:
    """The via-point planner of the module docstring, with a memory of one aim point per row.

    ``__call__(pose (N, 6), target (N, 3), obstacles (N, K, 4), kappa_hat)`` returns the aim points ``(N, 3)``;
    ``reset(rows)`` forgets rows' plans (new episodes). ``unplanned`` counts the rows that found no clear plan at the
    last replan (they steer away on the least-curved clear first arc, else keep their last aim point)."""

    margin: float = 0.3
    kappa_frac: float = 0.8
    clearances: tuple[float, ...] = (0.3, 1.0, 2.0)
    shifts: tuple[float, ...] = (0.0, 1.0, 2.0, 4.0)
    angles: int = 16
    samples: int = 24
    replan_every: int = 10

    def __post_init__(self):
        for name, lo in (("angles", 1), ("samples", 2), ("replan_every", 1)):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or not lo <= v <= 10_000:
                raise ValueError(f"{name} must be an integer in {lo}..10000, got {name}={v!r}")
        if isinstance(self.margin, bool) or not (math.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"margin must be a distance >= 0 mm, got margin={self.margin!r}")
        if isinstance(self.kappa_frac, bool) or not 0 < self.kappa_frac <= 1:
            raise ValueError(f"kappa_frac must be in (0, 1], got kappa_frac={self.kappa_frac!r}")
        self._aim = None
        self._age = None
        self.unplanned = 0

    def reset(self, rows=None) -> None:
        """Forget the plans of ``rows`` (all if None)."""
        if self._age is not None:
            if rows is None:
                self._age[:] = self.replan_every
            else:
                self._age[rows] = self.replan_every

    def _clear_arcs(self, p, t, k, n, length, obstacles):
        """Whether the arcs (``(P, 3)`` starts and headings, ``(P,)`` curvatures and lengths) keep clear of
        ``obstacles`` ``(P, K, 4)`` inflated by ``margin``: the polyline through ``samples`` points of each
        (:func:`~needle_gym.controllers.arcs.polyline_clear`; between two samples an arc bulges from its chord by
        ``L^2 k / 8``, 0.03 mm for 5 mm at k = 1/122 mm^-1: the margin covers it)."""
        s = np.linspace(0.0, 1.0, self.samples)[None, :] * length[:, None]
        return polyline_clear(arc_points(p, t, n, k, s), obstacles, self.margin)

    def _candidates(self, p, target, ob):
        """Via points ``(n, M, 3)`` and whether each is real ``(n, M)``: rings around each obstacle, normal to the
        chord tip -> target, at each clearance and shift along the chord."""
        chord = target - p
        chord /= np.linalg.norm(chord, axis=1, keepdims=True)
        e1, e2 = normal_basis(chord)
        phi = 2.0 * math.pi * np.arange(self.angles) / self.angles
        ring = np.cos(phi)[None, :, None] * e1[:, None, :] + np.sin(phi)[None, :, None] * e2[:, None, :]  # (n, A, 3)
        C, S = len(self.clearances), len(self.shifts)
        r = ob[:, :, 3]  # (n, K)
        rad = r[:, :, None] + self.margin + np.asarray(self.clearances)[None, None, :]  # (n, K, C)
        shift = (r[:, :, None] + self.margin) * np.asarray(self.shifts)[None, None, :]  # (n, K, S)
        cand = (ob[:, :, None, None, None, :3] + shift[:, :, None, :, None, None] * chord[:, None, None, None, None, :]
                + rad[:, :, :, None, None, None] * ring[:, None, None, None, :, :])  # (n, K, C, S, A, 3)
        return cand.reshape(p.shape[0], -1, 3), np.repeat(r > 0, C * S * self.angles, axis=1)

    def _plan(self, pose, target, obstacles, k_hat, previous=None):
        """Aim points ``(n, 3)`` for the poses (module docstring); the collision checks run only on the arcs that
        the curvature allows."""
        t, _, _ = tip_frame(pose[:, 3], pose[:, 4])
        p = pose[:, :3]
        kmax = self.kappa_frac * k_hat
        k, n, length, _ = arc_to(p, t, target)
        direct = (k <= kmax) & (np.sum((target - p) * t, -1) > 0) & self._clear_arcs(p, t, k, n, length, obstacles)
        aim = target.copy()
        self.unplanned = 0
        todo = np.flatnonzero(~direct & np.any(obstacles[:, :, 3] > 0, axis=1))
        if not todo.size:
            return aim
        ob, p, t, g = obstacles[todo], p[todo], t[todo], target[todo]
        cand, valid = self._candidates(p, g, ob)
        pp, tt = np.broadcast_to(p[:, None], cand.shape), np.broadcast_to(t[:, None], cand.shape)
        k1, n1, l1, t1 = arc_to(pp, tt, cand)
        gg = np.broadcast_to(g[:, None], cand.shape)
        k2, n2, l2, _ = arc_to(cand, t1, gg)
        ahead = valid & (np.sum((cand - pp) * tt, -1) > 0)
        feasible = ahead & (k1 <= kmax[todo, None]) & (k2 <= kmax[todo, None]) & (np.sum((gg - cand) * t1, -1) > 0)
        i, m = np.nonzero(feasible)
        ok = self._clear_arcs(pp[i, m], tt[i, m], k1[i, m], n1[i, m], l1[i, m], ob[i]) \
            & self._clear_arcs(cand[i, m], t1[i, m], k2[i, m], n2[i, m], l2[i, m], ob[i])
        cost = np.full(k1.shape, np.inf)
        cost[i[ok], m[ok]] = (k1 * k1 * l1 + k2 * k2 * l2)[i[ok], m[ok]]
        rows = np.arange(todo.size)
        best = np.argmin(cost, axis=1)
        found = np.isfinite(cost[rows, best])
        aim[todo[found]] = cand[rows[found], best[found]]
        self.unplanned = int((~found).sum())
        lost = np.flatnonzero(~found)
        if lost.size:
            # no clear plan: the via point whose first arc alone is clear of the obstacles, the least curvature
            # first (steer away as hard as the needle can), else the last aim point unless it is passed
            i, m = np.nonzero(ahead[lost])
            clear1 = self._clear_arcs(pp[lost[i], m], tt[lost[i], m], k1[lost[i], m], n1[lost[i], m],
                                      l1[lost[i], m], ob[lost[i]])
            fallback = np.full((lost.size, k1.shape[1]), np.inf)
            fallback[i[clear1], m[clear1]] = k1[lost[i[clear1]], m[clear1]]
            alt = np.argmin(fallback, axis=1)
            some = np.isfinite(fallback[np.arange(lost.size), alt])
            aim[todo[lost[some]]] = cand[lost[some], alt[some]]
            if previous is not None:
                prev = previous[todo[lost]]
                keep = ~some & (prev[:, 2] > p[lost, 2] + 0.5)
                aim[todo[lost[keep]]] = prev[keep]
        return aim

    def __call__(self, pose, target, obstacles, kappa_hat) -> np.ndarray:
        pose = np.asarray(pose, dtype=np.float64)
        N = pose.shape[0]
        if self._aim is None or self._aim.shape[0] != N:
            self._aim = np.asarray(target, dtype=np.float64).copy()
            self._age = np.full(N, self.replan_every)
        k_hat = np.broadcast_to(np.asarray(kappa_hat, dtype=np.float64), (N,))
        target = np.asarray(target, dtype=np.float64)
        # due: the plan is replan_every calls old, or its via point is passed (its depth within 0.5 mm of the tip's)
        due = np.flatnonzero((self._age >= self.replan_every) | (self._aim[:, 2] <= pose[:, 2] + 0.5))
        if due.size:
            self._aim[due] = self._plan(pose[due], target[due], np.asarray(obstacles)[due], k_hat[due],
                                        self._aim[due])
            self._age[due] = 0
        self._age += 1
        return self._aim.copy()
