"""A sampling-based planner for the 3-D task: an RRT over duty-cycled arcs, replanned from the pose it is given.

This is the rapid replanning of Patil, Burgner, Webster & Alterovitz, "Needle steering in 3-D via rapid
replanning", IEEE T-RO 30(4), 2014, reduced to the task's spheres, with the law of
:mod:`needle_gym.controllers.aim_and_spin` in place of their duty-cycled rotation schedule:

* **The tree** (:func:`needle_gym.controllers.rrt3d_tree.grow_trees`): nodes are tip poses, edges constant-curvature
  arcs of curvature in ``[0, kappa_frac k_hat]`` (duty cycling), goal-biased samples in the root's reachable set,
  the nearest node in the arcs' own metric (the arc length, infinite outside a node's reachable set), extension by
  at most ``step`` mm, every arc checked against the obstacles inflated by ``margin``, stopped at the first one-arc
  connection to the target's centre.
* **The command.** A plan is its via points (the nodes after the tip, the target last); ``__call__`` returns each
  row's next via point as the aim of :class:`~needle_gym.controllers.aim_and_spin.AimAndSpin` (the interface of
  :class:`~needle_gym.controllers.aim_and_spin.ArcPlanner`). At a replan the arc the law fits from the tip to that
  point is the plan's first arc itself, so the law turns the bevel toward its normal and sets the duty cycle
  ``1 - kappa / k_hat``; between replans it closes the loop on the pose. A via point within 0.5 mm of the tip's
  depth is passed: the next one is aimed at.
* **Replanning** every ``replan_every`` calls (20 periods of 0.1 s in the env: 2 s), from the pose it is given (the
  filter's estimate in the study) and the curvature ``k_hat`` it is told (the filter's curvature state, if any).
  First the previous plan is re-fitted from the pose through its remaining via points (each arc leaving with the
  last one's end heading): if every arc is still feasible and clear it is kept (``reused``; Patil et al. keep
  the previous plan while it stays valid), else a new tree is grown. No path to the target (``fallbacks`` counts
  them): the previous plan's via points, if any remain before the target; else, if the direct arc to the target
  passes an obstacle, the new tree's branch to its node nearest the target (clear and feasible), then the target;
  else the target directly (the law curves as hard as the needle can). On validation seeds of 'obstacles' at half
  the nominal curvature, aiming at the target directly instead of along that branch hit an obstacle in 1 run of
  500.
* **Randomness.** Each episode's rows draw from their own ``numpy.random.Generator``, seeded by ``seed`` and the
  episode's target and obstacles (:func:`episode_rng`): given its poses a row's plans depend on nothing else (not
  the batch, nor serial or Ray). A new target or obstacle set in a row is a new episode.

Cost (measured on 'obstacles' from the entry, one core): a tree 2.4 ms for one row, 0.4 ms per row in a batch of 500
(its rows' iterations run as one NumPy step; the targets are found in 2-14 iterations); a replan that keeps its plan
0.13 ms per row; a call between replans 0.04 ms; in the tuning's runs (batches of 100, a loaded machine, replanning
every 2 s) 0.07-0.09 ms per decision and env.

The defaults are :data:`RRT_DEFAULTS`, tuned on validation seeds 5000-5099 with the aim-and-spin law's tuned
settings (``needle_gym/studies/tuning3d/rrt.json``, written by :func:`needle_gym.studies.target3d_tuning.tune`); no
test seed was used to choose them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from needle_gym.controllers.arcs import arc_to, tip_frame
from needle_gym.controllers.rrt3d_tree import arc_clear, grow_trees

__all__ = ["RRTPlanner", "RRT_DEFAULTS", "episode_rng"]


def episode_rng(seed: int, target, obstacles) -> np.random.Generator:
    """The generator of one episode: a ``SeedSequence`` of ``seed`` and the bits of its ``target`` ``(3,)`` and
    ``obstacles`` ``(K, 4)`` (drawn by the env from the episode's seed: the same on any machine and batch)."""
    words = np.ascontiguousarray(np.concatenate([np.ravel(target), np.ravel(obstacles)]), dtype=np.float64)
    return np.random.default_rng(np.random.SeedSequence([int(seed), *words.view(np.uint32).tolist()]))


_INT = {"iterations": (1, 20000), "replan_every": (1, 10000)}
_REAL = {"step": (0.0, 200.0, "a length in (0, 200] mm"), "goal_bias": (0.0, 1.0, "a probability in [0, 1]"),
         "margin": (0.0, 20.0, "a clearance in [0, 20] mm"), "kappa_frac": (0.0, 1.0, "a fraction in (0, 1]"),
         "spacing": (0.0, 10.0, "a distance in (0, 10] mm")}


@dataclass
class RRTPlanner:
    """The planner of the module docstring, with a memory of one plan per row.

    ``__call__(pose (N, 6), target (N, 3), obstacles (N, K, 4), kappa_hat (N,) or float)`` returns aim points
    ``(N, 3)``; ``reset(rows)`` forgets rows' plans. Counters over the planner's life: ``trees`` (trees grown),
    ``reused`` (replans that kept the previous plan), ``fallbacks`` (replans that found no path); ``unplanned``:
    rows without a path at the last replan.

    Attributes:
        iterations: the tree's sampling iterations per replan.
        step: the longest arc of one extension, mm.
        goal_bias: the probability that a sample is the target's centre.
        margin: the clearance kept from every obstacle, mm.
        kappa_frac: the plans use at most this fraction of ``k_hat`` (a reserve for its error).
        replan_every: calls between replans (in the env, control periods of 0.1 s).
        spacing: the collision check's largest gap between points of an arc, mm.
        seed: mixed into each episode's generator.
        reuse: keep the previous plan while it stays feasible and clear (False: a new tree every replan).
    """

    iterations: int = 200
    step: float = 10.0
    goal_bias: float = 0.2
    margin: float = 0.5
    kappa_frac: float = 0.9
    replan_every: int = 20
    spacing: float = 1.0
    seed: int = 0
    reuse: bool = True

    def __post_init__(self):
        for name, (lo, hi) in _INT.items():
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {name}={v!r}")
        for name, (lo, hi, allowed) in _REAL.items():
            v = getattr(self, name)
            closed = name in ("goal_bias", "margin")
            ok = isinstance(v, (int, float, np.floating)) and not isinstance(v, (bool, np.bool_)) \
                and math.isfinite(v) and (lo <= v if closed else lo < v) and v <= hi
            if not ok:
                raise ValueError(f"{name} must be {allowed}, got {name}={v!r}")
        if isinstance(self.seed, (bool, np.bool_)) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got seed={self.seed!r}")
        if not isinstance(self.reuse, (bool, np.bool_)):
            raise ValueError(f"reuse must be True or False, got reuse={self.reuse!r}")
        self._via: list[np.ndarray] | None = None
        self.trees = self.reused = self.fallbacks = self.unplanned = 0

    def reset(self, rows=None) -> None:
        """Forget the plans and generators of ``rows`` (all if None): their next call starts a new episode."""
        if self._via is None:
            return
        for i in range(len(self._via)) if rows is None else np.atleast_1d(rows):
            self._key[i] = np.nan

    def _checked(self, pose, target, obstacles, kappa_hat):
        pose = np.asarray(pose, dtype=np.float64)
        if pose.ndim != 2 or pose.shape[1] < 6:
            raise ValueError(f"pose must be an array (N, 6) [x, y, z, alpha, beta, gamma], got shape {pose.shape}")
        N = pose.shape[0]
        target = np.asarray(target, dtype=np.float64)
        obstacles = np.asarray(obstacles, dtype=np.float64)
        if target.shape != (N, 3):
            raise ValueError(f"target must be an array ({N}, 3), got shape {target.shape}")
        if obstacles.ndim != 3 or obstacles.shape[0] != N or obstacles.shape[2] != 4:
            raise ValueError(f"obstacles must be an array ({N}, K, 4) of [centre, radius], got shape "
                             f"{obstacles.shape}")
        k = np.asarray(kappa_hat, dtype=np.float64)
        if k.ndim > 1 or (k.ndim == 1 and k.shape[0] != N) or not np.all(np.isfinite(k) & (k > 0)):
            raise ValueError(f"kappa_hat must be a curvature > 0 (1/mm), a float or ({N},), got {kappa_hat!r}")
        return pose[:, :6], target, obstacles, np.broadcast_to(k, (N,)).copy()

    def _still_valid(self, rows, p, t, kmax, obstacles) -> np.ndarray:
        """Whether each row's remaining via points, re-fitted from ``(p, t)`` arc by arc, stay feasible and
        clear (module docstring)."""
        ok = np.ones(rows.size, dtype=bool)
        lens = np.array([len(self._via[i]) for i in rows])
        p, t = p.copy(), t.copy()
        for j in range(int(lens.max(initial=0))):
            a = np.flatnonzero(ok & (lens > j))
            if not a.size:
                break
            v = np.stack([self._via[rows[i]][j] for i in a])
            k, n, length, t_end = arc_to(p[a], t[a], v)
            fine = (np.sum((v - p[a]) * t[a], axis=-1) > 0) & (k <= kmax[a])
            fine[fine] = arc_clear(p[a][fine], t[a][fine], n[fine], k[fine], length[fine], obstacles[a][fine],
                                   self.margin, self.spacing)
            ok[a[~fine]] = False
            p[a], t[a] = v, t_end
        return ok

    def _replan(self, rows, pose, target, obstacles, k_hat) -> None:
        t, _, _ = tip_frame(pose[rows, 3], pose[rows, 4])
        p, kmax = pose[rows, :3], self.kappa_frac * k_hat[rows]
        ob = obstacles[rows]
        have = np.array([self._via[i] is not None for i in rows], dtype=bool)
        keep = np.zeros(rows.size, dtype=bool)
        if self.reuse and have.any():
            h = np.flatnonzero(have)
            keep[h] = self._still_valid(rows[h], p[h], t[h], kmax[h], ob[h])
            self.reused += int(keep.sum())
        new = np.flatnonzero(~keep)
        self.unplanned = 0
        if not new.size:
            return
        rngs = [self._rng[rows[i]] for i in new]
        paths, _ = grow_trees(p[new], t[new], target[rows[new]], ob[new], kmax[new], rngs,
                              iterations=self.iterations, step=self.step, goal_bias=self.goal_bias,
                              margin=self.margin, spacing=self.spacing, partial=True)
        self.trees += int(new.size)
        # the direct arc to the target at whatever curvature it needs: does it pass an obstacle?
        k, n, length, _ = arc_to(p, t, target[rows])
        blocked = ~arc_clear(p, t, n, k, length, ob, self.margin, self.spacing)
        for i, path in zip(new, paths):
            r = rows[i]
            if path is not None and path.reaches:
                self._set(r, path.points[1:].copy())
                continue
            self.unplanned += 1
            self.fallbacks += 1
            if self._via[r] is not None and len(self._via[r]) > 1:
                continue  # the previous plan's via points
            if path is not None and blocked[i]:  # the clear branch toward the target, then the target
                self._set(r, np.concatenate([path.points[1:], target[r][None]]))
            else:
                self._set(r, target[r][None].copy())

    def __call__(self, pose, target, obstacles, kappa_hat) -> np.ndarray:
        pose, target, obstacles, k_hat = self._checked(pose, target, obstacles, kappa_hat)
        N = pose.shape[0]
        key = np.concatenate([target, obstacles.reshape(N, -1)], axis=1)
        if self._via is None or len(self._via) != N:
            self._via, self._rng = [None] * N, [None] * N
            self._key = np.full_like(key, np.nan)
            self._age = np.zeros(N, dtype=np.int64)
            self._head = target.copy()
        for i in np.flatnonzero(~np.all(key == self._key, axis=1)):  # a new episode
            self._key[i] = key[i]
            self._rng[i] = episode_rng(self.seed, target[i], obstacles[i])
            self._via[i] = None
            self._head[i] = target[i]
            self._age[i] = self.replan_every
        self._pass(pose)
        due = np.flatnonzero(self._age >= self.replan_every)
        if due.size:
            self._replan(due, pose, target, obstacles, k_hat)
            self._age[due] = 0
            self._pass(pose)
        self._age += 1
        return self._head.copy()

    def _set(self, i, via) -> None:
        self._via[i] = via
        self._head[i] = via[0]

    def _pass(self, pose) -> None:
        """Drop the via points within 0.5 mm of the tip's depth or behind it (the target stays)."""
        for i in np.flatnonzero(self._head[:, 2] <= pose[:, 2] + 0.5):
            v = self._via[i]
            if v is not None and len(v) > 1:
                ahead = v[:-1, 2] > pose[i, 2] + 0.5
                self._set(i, v[int(np.argmax(ahead)) if ahead.any() else len(v) - 1:])


#: the defaults of :class:`RRTPlanner`'s tuned settings (equal to the packaged tuning record: tested)
RRT_DEFAULTS = {f.name: f.default for f in fields(RRTPlanner) if f.name in ("iterations", "step", "goal_bias",
                                                                             "margin", "replan_every")}
