"""Model-predictive control of the 3-D needle with the obstacles as constraints, solved by IPOPT through CasADi.

**The problem.** From the pose ``[x, y, z, alpha, beta]``, eq. 6 in arc length ``s`` (insertion at 1 mm/s, so
``s`` is also the time) with the bevel's direction and the duty cycle folded into one curvature vector per move,
``w = (k cos gamma, k sin gamma)``:

    dx/ds = sin beta,  dy/ds = -cos beta sin alpha,  dz/ds = cos beta cos alpha,
    dalpha/ds = w1 / cos beta,  dbeta/ds = w2,

``|w| <= kappa_frac k_hat`` (what duty cycling can give). ``n_moves`` moves of equal arc length share the horizon's
length ``S``, itself a decision variable in ``[d, 2 d]`` (``d`` the distance to the target), each move ``substeps``
explicit-midpoint steps; multiple shooting (the states at every step are variables tied by equality constraints).
Cost: ``w_terminal |p(S) - g|^2 + r_w sum h |w|^2``. Constraints: every step's tip at least ``sqrt((r + margin)^2 +
(h/2)^2)`` from every obstacle's centre (``h`` the step's length: the chord to the next tip then keeps ``r +
margin``), softened by one slack per obstacle at :data:`SLACK_PRICE` (a pose already inside a margin still has a
plan). This is the variable-curvature arc model of Patil et al. 2014 as an optimal-control problem over the whole
remaining insertion, solved again every ``replan_every`` calls from the pose it is given.

**The warm start.** A replan starts from the last plan's primal-dual solution, shifted by the whole moves inserted
since (:meth:`TargetMPC.shift`; the states re-predicted from the new pose along the shifted moves), with IPOPT's
warm-start options (:data:`~needle_gym.controllers.mpc_ipopt.WARM_OPTIONS`, as the 2-D MPC's): on 6 validation runs
of the obstacle scenario a replan took a median of 11 iterations against 43 from the primal plan alone, and 7 of
354 solves hit the iteration cap against 36. The saving is the warm-start options' (the barrier parameter started
small next to a good primal point): the same start with zero multipliers takes about as few iterations (three
replans: 17/9/9 iterations with the shifted multipliers, 14/10/10 with zeros, 40/41/109 from the primal plan
alone). ``tests/controllers/test_mpc3d.py`` checks that it saves iterations and reaches the cold solve's optimum.

**The law.** Between solves each row follows its plan's curvature vector of the move it is in (by the arc length
inserted since the solve): the bevel toward ``w`` and the duty cycle for ``|w|``, by
:meth:`needle_gym.controllers.aim_and_spin.AimAndSpin.steer`. CasADi is imported when a controller is built (the
``mpc`` extra).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from needle_gym.controllers.aim_and_spin import AimAndSpin
from needle_gym.controllers.arcs import tip_frame
from needle_gym.controllers.mpc_ipopt import WARM_OPTIONS, import_casadi

__all__ = ["TargetMPC"]

_FAR = 1e4  # where an absent obstacle's slot is put (radius 0), mm
#: the price of a plan's slack inside an obstacle's margin (per mm^2): an exact penalty, so that a pose already
#: inside the margin (the estimate's error) still has a plan, the one that leaves it fastest
SLACK_PRICE = 1e4


def _rates(q, w, sin, cos):
    """Eq. 6 in arc length with the curvature vector ``w`` (module docstring): the five rates."""
    _, _, _, a, b = q
    return (sin(b), -cos(b) * sin(a), cos(b) * cos(a), w[0] / cos(b), w[1])


def _midpoint(q, w, h, sin, cos):
    """One explicit-midpoint step of :func:`_rates`."""
    k1 = _rates(q, w, sin, cos)
    mid = [qi + 0.5 * h * ki for qi, ki in zip(q, k1)]
    k2 = _rates(mid, w, sin, cos)
    return [qi + h * ki for qi, ki in zip(q, k2)]


def _shifted(blocks: np.ndarray, d: int) -> np.ndarray:
    """The rows of ``blocks`` (one per move or step) moved ``d`` rows earlier, the last row repeated into the
    ``d`` rows left at the end (a plan, or its multipliers, after ``d`` of its moves were used; ``d <= len``)."""
    return np.concatenate([blocks[d:], np.repeat(blocks[-1:], d, axis=0)])


@dataclass
class TargetMPC:
    """The MPC of the module docstring for up to ``max_obstacles`` spheres. ``__call__(pose (N, 6), target (N, 3),
    obstacles (N, K, 4), kappa_hat)`` returns actions ``(N, 2)``; ``dt``: the env's control period (s), to count
    the arc length inserted between solves. ``last_solve``: the iterations and success of the last solves."""

    n_moves: int = 12
    substeps: int = 3
    margin: float = 0.3
    kappa_frac: float = 0.9
    w_terminal: float = 1.0
    r_w: float = 100.0
    replan_every: int = 20
    dt: float = 0.1
    max_obstacles: int = 2
    max_iter: int = 300
    warm_multipliers: bool = True
    steer: AimAndSpin = field(default_factory=AimAndSpin)

    def __post_init__(self):
        for name in ("n_moves", "substeps", "replan_every", "max_obstacles", "max_iter"):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or not 1 <= v <= 1000:
                raise ValueError(f"{name} must be an integer in 1..1000, got {name}={v!r}")
        for name in ("margin", "w_terminal", "r_w", "dt"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {name}={v!r}")
        if isinstance(self.kappa_frac, bool) or not 0 < self.kappa_frac <= 1:
            raise ValueError(f"kappa_frac must be in (0, 1], got kappa_frac={self.kappa_frac!r}")
        self._build()
        self._plans = None
        self._targets = None
        self.last_solve: dict = {}
        self.last_multipliers = None

    def _build(self) -> None:
        ca = import_casadi()
        N, ss, K = self.n_moves, self.substeps, self.max_obstacles
        M = N * ss
        S = ca.SX.sym("S")
        W = ca.SX.sym("W", 2, N)
        X = ca.SX.sym("X", 5, M)
        slack = ca.SX.sym("slack", K)  # how far inside an obstacle's margin the plan may go (mm^2), at a price
        p = ca.SX.sym("p", 5 + 3 + 4 * K + 1)  # pose0 (5), target (3), obstacles (K x 4), kmax
        q = [p[i] for i in range(5)]
        g, kmax = p[5:8], p[8 + 4 * K]
        h = S / M
        gaps, cons, cost = [], [], 0
        for j in range(M):
            w = W[:, j // ss]
            gaps.append(X[:, j] - ca.vertcat(*_midpoint(q, w, h, ca.sin, ca.cos)))
            q = [X[i, j] for i in range(5)]
            for o in range(K):  # a chord of length h between nodes this far out stays r + margin away
                c, r = p[8 + 4 * o: 11 + 4 * o], p[11 + 4 * o]
                cons.append(ca.sumsqr(X[:3, j] - c) - (r + self.margin) ** 2 - (h / 2) ** 2 + slack[o])
        for j in range(N):
            cons.append(kmax ** 2 - ca.sumsqr(W[:, j]))
            cost += self.r_w * (S / N) * ca.sumsqr(W[:, j])
        cost += self.w_terminal * ca.sumsqr(X[:3, M - 1] - g) + SLACK_PRICE * ca.sum1(slack)
        nlp = {"x": ca.vertcat(S, ca.vec(W), ca.vec(X), slack), "p": p, "f": cost,
               "g": ca.vertcat(*gaps, *cons)}
        opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.max_iter": self.max_iter,
                "ipopt.tol": 1e-8, "ipopt.acceptable_tol": 1e-5}
        self._solver = ca.nlpsol("needle_mpc3d", "ipopt", nlp, opts)
        self._warm_solver = ca.nlpsol("needle_mpc3d_warm", "ipopt", nlp, {**opts, **WARM_OPTIONS})
        self._n_gaps, self._n_cons = 5 * M, len(cons)
        self._M = M

    def _rollout(self, q0, W, S) -> np.ndarray:
        """The states ``(M, 5)`` the plan ``W (2, N)`` over length ``S`` predicts from ``q0`` (5,)."""
        q, h, out = list(q0), S / self._M, np.empty((self._M, 5))
        for j in range(self._M):
            q = _midpoint(q, W[:, j // self.substeps], h, np.sin, np.cos)
            out[j] = q
        return out

    def solve(self, pose, target, obstacles, kmax, warm=None, lam=None):
        """``(W (2, N), S, success, iterations)`` for one row: ``pose (6,)``, ``target (3,)``, ``obstacles (K, 4)``,
        ``kmax`` the largest curvature allowed; ``warm``: ``(W, S)`` to start from, ``lam``: with it, the
        multipliers ``(lam_x, lam_g)`` to start from (:meth:`shift`; the warm solver, module docstring). Without a
        start (a cold solve: an episode's first) it starts from the straight line and from arcs of half ``kmax``
        curving four ways, and keeps the best converged plan (the obstacle constraints make the problem
        non-convex). ``last_multipliers``: the returned plan's ``(lam_x, lam_g)``, None where it did not converge."""
        if warm is not None:
            return self._solve(pose, target, obstacles, kmax, warm, lam=lam)
        d = float(np.linalg.norm(target - pose[:3]))
        starts = [None] + [(np.tile(0.5 * kmax * np.array([[math.cos(a)], [math.sin(a)]]), self.n_moves), d)
                           for a in (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi)]
        best, iters = None, 0
        for start in starts:
            W, S, ok, it, f = self._solve(pose, target, obstacles, kmax, start, cost=True)
            iters += it
            if ok and (best is None or f < best[3]):
                best = (W, S, ok, f, self.last_multipliers)
        if best is None:
            self.last_multipliers = None
            return W, S, False, iters
        self.last_multipliers = best[4]
        return best[0], best[1], True, iters

    def shift(self, lam_x, lam_g, moves: int):
        """The multipliers ``(lam_x, lam_g)`` of a solution shifted by ``moves`` whole moves, as the plan is (each
        per-move and per-step block by that many moves, the last block repeated; the horizon's and the slacks'
        kept). Layout: ``x = [S, W by move (2 N), X by step (5 M), slack (K)]``, ``g = [gaps by step (5 M),
        obstacle constraints by step (M K), curvature bounds by move (N)]``."""
        N, ss, K, M = self.n_moves, self.substeps, self.max_obstacles, self._M
        u = min(int(moves), N)
        if u == 0:
            return lam_x, lam_g

        def blocks(v, width, d):
            return _shifted(v.reshape(-1, width), d).ravel()

        x1, x2 = 1 + 2 * N, 1 + 2 * N + 5 * M
        lx = np.concatenate([lam_x[:1], blocks(lam_x[1:x1], 2, u), blocks(lam_x[x1:x2], 5, u * ss), lam_x[x2:]])
        g1, g2 = 5 * M, 5 * M + M * K
        lg = np.concatenate([blocks(lam_g[:g1], 5, u * ss), blocks(lam_g[g1:g2], K, u * ss), blocks(lam_g[g2:], 1, u)])
        return lx, lg

    def _solve(self, pose, target, obstacles, kmax, warm, cost: bool = False, lam=None):
        K = self.max_obstacles
        obs = np.zeros((K, 4))
        obs[:, :3] = _FAR
        live = obstacles[obstacles[:, 3] > 0][:K]
        obs[: len(live)] = live
        q0 = pose[:5]
        d = float(np.linalg.norm(target - pose[:3]))
        W0, S0 = warm if warm is not None else (np.zeros((2, self.n_moves)), d)
        S0 = float(np.clip(S0, d, 2 * d))
        x0 = np.concatenate([[S0], W0.T.ravel(), self._rollout(q0, W0, S0).ravel(), np.zeros(K)])
        nv = x0.size
        lbx, ubx = np.full(nv, -np.inf), np.full(nv, np.inf)
        lbx[0], ubx[0] = d, 2 * d
        lbx[-K:] = 0.0
        lbg = np.concatenate([np.zeros(self._n_gaps), np.zeros(self._n_cons)])
        ubg = np.concatenate([np.zeros(self._n_gaps), np.full(self._n_cons, np.inf)])
        par = np.concatenate([q0, target, obs.ravel(), [kmax]])
        args = dict(x0=x0, p=par, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        solver = self._solver
        if lam is not None:
            solver = self._warm_solver
            args.update(lam_x0=lam[0], lam_g0=lam[1])
        r = solver(**args)
        x = np.asarray(r["x"]).ravel()
        st = solver.stats()
        W, S, ok = x[1:1 + 2 * self.n_moves].reshape(self.n_moves, 2).T, float(x[0]), bool(st["success"])
        self.last_multipliers = (np.asarray(r["lam_x"]).ravel(), np.asarray(r["lam_g"]).ravel()) if ok else None
        if not ok and warm is not None:  # IPOPT gave up: keep following the start (the last plan)
            W, S = W0, S0
        return (W, S, ok, int(st["iter_count"])) + ((float(r["f"]),) if cost else ())

    def reset(self, rows=None) -> None:
        """Forget the plans of ``rows`` (all if None): their next call solves cold, a new episode."""
        if self._plans is not None:
            for i in range(len(self._plans)) if rows is None else np.atleast_1d(rows).tolist():
                self._plans[i] = None
                self._age[i] = self.replan_every

    def __call__(self, pose, target, obstacles, kappa_hat) -> np.ndarray:
        pose = np.asarray(pose, dtype=np.float64)
        target, obstacles = np.asarray(target, dtype=np.float64), np.asarray(obstacles, dtype=np.float64)
        n = pose.shape[0]
        k_hat = np.broadcast_to(np.asarray(kappa_hat, dtype=np.float64), (n,))
        if self._plans is None or len(self._plans) != n:
            self._plans = [None] * n
            self._age = np.full(n, self.replan_every)
            self._targets = target.copy()
        new = np.flatnonzero(np.any(target != self._targets, axis=1))
        if new.size:  # a row's target moved: a new episode (a vector env's autoreset), not a replan of the last
            self.reset(new)
            self._targets[new] = target[new]
        iters, ok = [], []
        for i in np.flatnonzero(self._age >= self.replan_every).tolist():
            warm = lam = None
            if self._plans[i] is not None:  # the last plan, its moves shifted by the arc length inserted since
                W, S, _, lam = self._plans[i]
                used = int(self._age[i] * self.dt / (S / self.n_moves))
                warm = (_shifted(W.T, min(used, self.n_moves)).T, S - self._age[i] * self.dt)
                lam = self.shift(*lam, used) if lam is not None and self.warm_multipliers else None
            W, S, success, it = self.solve(pose[i], target[i], obstacles[i], self.kappa_frac * k_hat[i], warm, lam)
            self._plans[i] = (W, S, success, self.last_multipliers)
            self._age[i] = 0
            iters.append(it)
            ok.append(success)
        if iters:
            self.last_solve = dict(iterations=iters, success=ok)
        w = np.empty((n, 2))
        for i in range(n):
            W, S = self._plans[i][:2]
            j = min(int(self._age[i] * self.dt / max(S / self.n_moves, 1e-9)), self.n_moves - 1)
            w[i] = W[:, j]
        self._age += 1
        _, e_a, e_b = tip_frame(pose[:, 3], pose[:, 4])
        k = np.linalg.norm(w, axis=1)
        nrm = (w[:, :1] * e_a + w[:, 1:] * e_b) / np.maximum(k, 1e-12)[:, None]
        nrm = np.where((k > 1e-12)[:, None], nrm, e_a)
        return self.steer.steer(pose, nrm, k, k_hat)
