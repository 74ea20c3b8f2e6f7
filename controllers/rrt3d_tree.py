"""The tree of :mod:`needle_gym.controllers.rrt3d`: a rapidly-exploring random tree over duty-cycled arcs, grown
for many rows at once.

**Model** (Patil, Burgner, Webster & Alterovitz, "Needle steering in 3-D via rapid replanning", IEEE T-RO 30(4),
2014, sec. III-IV). A node is a tip position ``p`` and unit heading ``t``; an edge is a circular arc leaving ``p``
along ``t`` with a curvature in ``[0, kmax]`` (duty cycling: Minhas et al. 2007), ``kmax = kappa_frac k_hat``. A
point ``s`` at ``a = (s - p) . t`` ahead and ``h`` off the heading's line is reached by one such arc iff
``a > 0`` and ``2 h / (a^2 + h^2) <= kmax`` (:func:`~needle_gym.controllers.arcs.arc_to`), i.e. ``h <= R - sqrt(R^2
- a^2)``, ``R = 1 / kmax``: the node's reachable set, bounded by its maximum-curvature arcs.

**One iteration**, for every row still searching: draw a sample, the target with probability ``goal_bias``, else
uniformly in the root's reachable set up to the target's distance along the root's heading (``a ~ U(0, A)``, ``h =
h_max(a) sqrt(v)``, a uniform angle about the heading); its nearest node in Patil's metric: the length of the arc
from the node to the sample if the sample is in the node's reachable set, else infinity (no node: a wasted draw);
extend from that node along that arc by ``min(step, length)``; keep the new node if the arc's points every
``spacing`` mm keep ``margin`` clear of every obstacle (:func:`~needle_gym.controllers.arcs.polyline_clear`) and it
does not pass the target's depth; then try to connect the new node to the target by one clear, feasible arc. The
first connection ends the row's search (the RRT's first solution, as Patil et al. use it in rapid replanning).

**Randomness.** Row i draws only from ``rngs[i]``, one ``(iterations, 4)`` block per tree: a row's tree does not
depend on the other rows of the batch (so a study's numbers are the same batched, split, serial or on Ray).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from needle_gym.controllers.arcs import arc_points, arc_to, normal_basis, polyline_clear

__all__ = ["ArcPath", "grow_trees", "connect", "arc_clear"]


@dataclass(frozen=True)
class ArcPath:
    """A path of ``m`` tangent-continuous arcs: ``points`` ``(m + 1, 3)`` from the start to the target (``reaches``)
    or to the tree's node nearest it, ``headings`` ``(m + 1, 3)`` at those points, and each arc's ``kappa``,
    ``normal`` ``(m, 3)`` (the direction it curves toward) and ``length`` ``(m,)`` (mm)."""

    points: np.ndarray
    headings: np.ndarray
    kappa: np.ndarray
    normal: np.ndarray
    length: np.ndarray
    reaches: bool = True


def arc_clear(p, t, n, kappa, length, obstacles, margin: float, spacing: float) -> np.ndarray:
    """``(R,)``: whether each arc (starts and headings ``(R, 3)``, normals, curvatures and lengths) keeps ``margin``
    clear of ``obstacles`` ``(R, K, 4)``: the polyline through points at most ``spacing`` mm apart along it (between
    two the arc bulges from its chord by ``spacing^2 kappa / 8``, 0.003 mm at 1 mm and 1/50 mm^-1)."""
    if p.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    m = int(min(max(math.ceil(float(np.max(length)) / spacing), 1), 1000)) + 1
    s = np.linspace(0.0, 1.0, m)[None, :] * length[:, None]
    return polyline_clear(arc_points(p, t, n, kappa, s), obstacles, margin)


def connect(p, t, goal, obstacles, kmax, margin: float, spacing: float):
    """The one-arc connection of each ``(p, t)`` to ``goal`` (each ``(R, 3)``): ``(ok, kappa, normal, length)``,
    ``ok`` where the arc is ahead, within ``kmax`` and clear."""
    k, n, length, _ = arc_to(p, t, goal)
    ok = (np.sum((goal - p) * t, axis=-1) > 0) & (k <= kmax)
    i = np.flatnonzero(ok)
    ok[i] = arc_clear(p[i], t[i], n[i], k[i], length[i], obstacles[i], margin, spacing)
    return ok, k, n, length


def _samples(u, p, t, e1, e2, goal, reach, kmax, goal_bias):
    """The iteration's samples ``(R, 3)`` from the draws ``u`` ``(R, 4)`` (module docstring)."""
    R = 1.0 / kmax
    a = reach * u[:, 1]
    h = (R - np.sqrt(np.maximum(R * R - a * a, 0.0))) * np.sqrt(u[:, 2])
    phi = 2.0 * math.pi * u[:, 3]
    s = p + a[:, None] * t + h[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    return np.where((u[:, 0] < goal_bias)[:, None], goal, s)


class _Trees:
    """The nodes of ``R`` trees with room for ``M`` each: positions ``P`` and headings ``T`` ``(R, M, 3)``, the arc
    from each node's ``parent`` (``K``, ``Nrm``, ``L``), ``count`` nodes per row; ``goal_node`` (-1: none yet) and
    the arc that connects it to the goal (``fk``, ``fn``, ``fl``; ``fl = 0``: the node is the goal)."""

    def __init__(self, p, t, M):
        R = p.shape[0]
        self.P, self.T = np.zeros((R, M, 3)), np.zeros((R, M, 3))
        self.K, self.L, self.Nrm = np.zeros((R, M)), np.zeros((R, M)), np.zeros((R, M, 3))
        self.parent = np.full((R, M), -1)
        self.P[:, 0] = p
        self.T[:] = t[:, None, :]  # unused slots too: a unit heading (they are masked, but arc_to runs on them)
        self.count = np.ones(R, dtype=np.int64)
        self.goal_node = np.full(R, -1)
        self.fk, self.fl, self.fn = np.zeros(R), np.zeros(R), np.zeros((R, 3))

    def reached(self, r, idx, ok, k, n, length) -> None:
        """Rows ``r[ok]`` reach the goal from their nodes ``idx[ok]`` by the arcs ``(k, n, length)``."""
        self.goal_node[r[ok]] = idx[ok]
        self.fk[r[ok]], self.fn[r[ok]], self.fl[r[ok]] = k[ok], n[ok], length[ok]

    def nearest(self, r, s, kmax):
        """Each row's nearest node to its sample ``s`` in the arcs' metric: ``(has, j, kappa, normal, length)`` of
        the rows that have one."""
        m = int(self.count[r].max())
        Pn, Tn = self.P[r, :m], self.T[r, :m]
        kk, nn, ll, _ = arc_to(Pn, Tn, s[:, None, :])
        ahead = np.sum((s[:, None, :] - Pn) * Tn, axis=-1) > 0
        real = np.arange(m)[None, :] < self.count[r, None]
        dist = np.where(ahead & real & (kk <= kmax[:, None]), ll, np.inf)
        j = np.argmin(dist, axis=1)
        rows = np.arange(r.size)
        has = np.isfinite(dist[rows, j])
        j, rows = j[has], rows[has]
        return has, j, kk[rows, j], nn[rows, j], ll[rows, j]

    def add(self, r, j, end, t_end, k, length, n) -> np.ndarray:
        """New nodes of rows ``r`` from their nodes ``j``; returns their indices."""
        idx = self.count[r]
        self.P[r, idx], self.T[r, idx], self.parent[r, idx] = end, t_end, j
        self.K[r, idx], self.L[r, idx], self.Nrm[r, idx] = k, length, n
        self.count[r] += 1
        return idx

    def path(self, i, goal, partial: bool = False) -> ArcPath | None:
        """Row ``i``'s path from its root to ``goal`` ``(3,)``; without one, None, or with ``partial`` the path to
        its node nearest ``goal`` (None if that is the root)."""
        g = int(self.goal_node[i])
        if g < 0:
            if not partial:
                return None
            g = int(np.argmin(np.linalg.norm(self.P[i, :self.count[i]] - goal, axis=1)))
            if g == 0:
                return None
        reaches = self.goal_node[i] >= 0
        chain = []
        while g > 0:
            chain.append(g)
            g = int(self.parent[i, g])
        chain = [0] + chain[::-1]
        pts, hds = list(self.P[i, chain]), list(self.T[i, chain])
        ks, ns, ls = list(self.K[i, chain[1:]]), list(self.Nrm[i, chain[1:]]), list(self.L[i, chain[1:]])
        if reaches and self.fl[i] > 0:
            th = self.fk[i] * self.fl[i]
            pts.append(goal.copy())
            hds.append(math.cos(th) * hds[-1] + math.sin(th) * self.fn[i])
            ks.append(self.fk[i])
            ns.append(self.fn[i])
            ls.append(self.fl[i])
        return ArcPath(np.array(pts), np.array(hds), np.array(ks), np.array(ns).reshape(-1, 3), np.array(ls),
                       bool(reaches))


def grow_trees(p, t, goal, obstacles, kmax, rngs, *, iterations: int, step: float, goal_bias: float,
               margin: float, spacing: float = 1.0, partial: bool = False) -> tuple[list[ArcPath | None], np.ndarray]:
    """One tree per row (module docstring) from the tips ``p`` and unit headings ``t`` ``(R, 3)`` to ``goal``
    ``(R, 3)`` past ``obstacles`` ``(R, K, 4)`` with curvature at most ``kmax`` ``(R,)``, row i drawing from
    ``rngs[i]``: ``(paths, iterations used)``, a path ``None`` where none was found (with ``partial``: the path to
    the tree's node nearest the goal, ``reaches=False``, unless that is the root)."""
    tree = _Trees(p, t, iterations + 1)
    used = np.zeros(p.shape[0], dtype=np.int64)
    ok, kg, ng, lg = connect(p, t, goal, obstacles, kmax, margin, spacing)  # from the root first
    tree.reached(np.arange(p.shape[0]), np.zeros(p.shape[0], dtype=np.int64), ok, kg, ng, lg)
    reach = np.sum((goal - p) * t, axis=-1)
    search = np.flatnonzero(~ok & (reach > 0))
    draws = {int(r): rngs[r].random((iterations, 4)) for r in search}
    e1, e2 = normal_basis(t)
    for it in range(iterations):
        r = search[tree.goal_node[search] < 0]
        if not r.size:
            break
        used[r] += 1
        u = np.stack([draws[int(i)][it] for i in r])
        s = _samples(u, p[r], t[r], e1[r], e2[r], goal[r], reach[r], kmax[r], goal_bias)
        has, j, k0, n0, l0 = tree.nearest(r, s, kmax[r])
        r = r[has]
        if not r.size:
            continue
        p0, t0, L0 = tree.P[r, j], tree.T[r, j], np.minimum(step, l0)
        end = arc_points(p0, t0, n0, k0, L0[:, None])[:, 0]
        keep = (end[:, 2] <= goal[r, 2] + 1e-9) & arc_clear(p0, t0, n0, k0, L0, obstacles[r], margin, spacing)
        r, j, p0, t0, n0, k0, L0, end = (x[keep] for x in (r, j, p0, t0, n0, k0, L0, end))
        if not r.size:
            continue
        th = (k0 * L0)[:, None]
        t_end = np.cos(th) * t0 + np.sin(th) * n0
        idx = tree.add(r, j, end, t_end, k0, L0, n0)
        at_goal = np.linalg.norm(end - goal[r], axis=1) < 1e-9
        ok, kg, ng, lg = connect(end, t_end, goal[r], obstacles[r], kmax[r], margin, spacing)
        lg = np.where(at_goal, 0.0, lg)  # the node is the goal: no connecting arc
        tree.reached(r, idx, ok | at_goal, kg, ng, lg)
    return [tree.path(i, goal[i], partial) for i in range(p.shape[0])], used
