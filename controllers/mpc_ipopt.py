"""The MPC problem of :mod:`needle_gym.controllers.mpc`, solved by IPOPT through CasADi (``MPC(solver="ipopt")``).

The same problem as :func:`~needle_gym.controllers.mpc.shooting_cost`: eq. 9 stepped by explicit Euler with
h = period / substeps, the moves ``a`` in [-1, 1] held over ``substeps`` steps each, the same stage, terminal and
effort costs and the soft bound on |gamma|. Written as multiple shooting: the decision variables are the N moves
and the M = N substeps predicted states, tied by the Euler steps as equality constraints, so that IPOPT's exact
Hessian (CasADi's automatic differentiation) is sparse. One NLP is built per controller and solved row after row
with each row's state, curvature and reference as parameters.

Warm start: a row's first decision (or a stateless ``plan``) starts IPOPT from the given moves and the states they
predict, at IPOPT's default barrier parameter. A row's next decisions start from the previous solution shifted by
one move -- the moves (with the states they predict from the row's new state) and the multipliers of the Euler
constraints and of the move bounds -- with IPOPT's warm-start options (``warm_start_init_point``, bound pushes 1e-9)
and the barrier parameter started at 1e-5 (:data:`WARM_OPTIONS`): in closed loop from the paper's start this takes
5.5 iterations per decision against 10 with the moves and states alone (40 decisions;
``tests/controllers/test_mpc_ipopt.py`` checks that it saves iterations and reaches the same optimum). A small
barrier parameter would cost a cold solve 40 iterations instead of 15, hence two solvers on one NLP.

Why this engine: CasADi with IPOPT is the solver under do-mpc and acados' users, a well-kept package with IPOPT
inside its wheel; on one row it converges to the optimum in about 15 iterations and 6-11 ms, where the batched
L-BFGS-B of :class:`~needle_gym.controllers.mpc.MPC` needs about 250 iterations and half a second to get within
1e-3 (measured by ``needle-gym bench``, section mpc). CasADi is imported only here, when a solver is built.
"""

from __future__ import annotations

import numpy as np

__all__ = ["IpoptPlanner", "import_casadi", "WARM_OPTIONS"]

#: IPOPT's options for a decision started from the previous one's primal-dual solution (module docstring)
WARM_OPTIONS = {"ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-9,
                "ipopt.warm_start_bound_frac": 1e-9, "ipopt.warm_start_slack_bound_push": 1e-9,
                "ipopt.warm_start_slack_bound_frac": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9,
                "ipopt.mu_init": 1e-5}


def _euler_step(x, b, g, u, k, h, sin, cos):
    """One explicit Euler step of eq. 9 (the step of ``shooting_cost``), in CasADi's symbols or in floats."""
    return x + h * sin(b), b + h * k * sin(g), g + h * (u - k * cos(g) * sin(b) / cos(b))


def import_casadi():
    """The casadi module (a dependency of needle-gym), or an ``ImportError`` saying how to install it."""
    try:
        import casadi
    except ImportError as err:  # pragma: no cover - a dependency of the package
        raise ImportError("the IPOPT solver needs CasADi, a dependency of needle-gym: pip install casadi") from err
    return casadi


class IpoptPlanner:
    """One MPC problem (the weights of ``cost_kwargs``, ``n_moves`` moves) as a CasADi NLP solved by IPOPT.

    ``cost_kwargs``: what :func:`~needle_gym.controllers.mpc.shooting_cost` takes besides the moves, state,
    curvature and reference (``u_max, period, substeps, q_x, q_v, r_u, w_terminal, gamma_max, q_gamma``).
    ``tol``: IPOPT's convergence tolerance; ``max_iter``: its iteration cap; ``options``: more IPOPT/CasADi options
    (``{"ipopt.<name>": value}``) for both solvers."""

    def __init__(self, n_moves: int, cost_kwargs: dict, *, tol: float = 1e-10, max_iter: int = 500,
                 options: dict | None = None):
        ca = import_casadi()
        c = dict(cost_kwargs)
        nm, ss = int(n_moves), int(c["substeps"])
        m, h = nm * ss, c["period"] / ss
        self.n_moves, self.substeps, self.u_max = nm, ss, float(c["u_max"])
        a, xs, p = ca.SX.sym("a", nm), ca.SX.sym("X", 3, m), ca.SX.sym("p", 4 + 2 * m)  # p: s0, k, r_j, r'_j
        k, prev, cost, gaps = p[3], p[0:3], 0, []
        for j in range(m):
            step = _euler_step(prev[0], prev[1], prev[2], c["u_max"] * a[j // ss], k, h, ca.sin, ca.cos)
            gaps.append(xs[:, j] - ca.vertcat(*step))
            prev = xs[:, j]
            e, d = xs[0, j] - p[4 + j], ca.sin(xs[1, j]) - p[4 + m + j]
            over = ca.fmax(ca.fabs(xs[2, j]) - c["gamma_max"], 0)
            cost += h * (c["q_x"] * e ** 2 + c["q_v"] * d ** 2 + c["q_gamma"] * over ** 2)
        cost += c["w_terminal"] * (c["q_x"] * e ** 2 + c["q_v"] * d ** 2) + c["period"] * c["r_u"] * ca.sumsqr(a)
        nlp = {"x": ca.vertcat(a, ca.vec(xs)), "p": p, "f": cost, "g": ca.vertcat(*gaps)}
        opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.tol": float(tol),
                "ipopt.max_iter": int(max_iter), **(options or {})}
        self._solver = ca.nlpsol("needle_mpc", "ipopt", nlp, opts)
        self._warm_solver = ca.nlpsol("needle_mpc_warm", "ipopt", nlp, {**opts, **WARM_OPTIONS})
        self.n_lam_x, self.n_lam_g = nm + 3 * m, 3 * m
        self._lbx = np.concatenate([-np.ones(nm), np.full(3 * m, -np.inf)])
        self._ubx = -self._lbx
        self._h, self._m = h, m
        self.last_solve: dict = {}

    def _rollout(self, s0, k, a) -> np.ndarray:
        """The M states the moves ``a`` (N,) predict from ``s0`` (3,): the warm start of the state variables."""
        x, b, g = s0
        out = np.empty((self._m, 3))
        for j in range(self._m):
            x, b, g = _euler_step(x, b, g, self.u_max * a[j // self.substeps], k, self._h, np.sin, np.cos)
            out[j] = x, b, g
        return out

    def shift(self, lam_x: np.ndarray, lam_g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Multipliers ``(lam_x (B, N + 3M), lam_g (B, 3M))`` of a solution shifted by one move, as the plan is: the
        moves' bound multipliers by one (the last repeated), the states' zero (they are unbounded), the Euler
        constraints' by ``substeps`` steps (the last step's repeated)."""
        nm, ss = self.n_moves, self.substeps
        lx = np.zeros_like(lam_x)
        lx[:, : nm - 1], lx[:, nm - 1] = lam_x[:, 1:nm], lam_x[:, nm - 1]
        lg = np.concatenate([lam_g[:, 3 * ss:], np.tile(lam_g[:, -3:], ss)], axis=1)
        return lx, lg

    def solve(self, s, k, ref, a0, lam=None) -> np.ndarray:
        """The optimal moves (B, N) in [-1, 1] for the rows' states ``s`` (B, 3), curvatures ``k`` (B,),
        references ``ref`` (B, M, 2) and starts ``a0`` (B, N); each row solved on its own. ``lam``: None or the
        shifted multipliers ``(lam_x, lam_g)`` of the rows' previous solutions (:meth:`shift`; a row of NaN: none),
        which start a row by the warm solver (module docstring). ``last_solve`` then holds each row's iterations,
        success and multipliers."""
        n = s.shape[0]
        out, iters, ok = np.empty_like(a0), [], []
        lam_x, lam_g = np.empty((n, self.n_lam_x)), np.empty((n, self.n_lam_g))
        for i in range(n):
            p = np.concatenate([s[i], [k[i]], ref[i, :, 0], ref[i, :, 1]])
            x0 = np.concatenate([a0[i], self._rollout(s[i], k[i], a0[i]).ravel()])
            args = dict(x0=x0, p=p, lbx=self._lbx, ubx=self._ubx, lbg=0.0, ubg=0.0)
            solver = self._solver
            if lam is not None and np.isfinite(lam[0][i]).all() and np.isfinite(lam[1][i]).all():
                solver = self._warm_solver
                args.update(lam_x0=lam[0][i], lam_g0=lam[1][i])
            r = solver(**args)
            out[i] = np.clip(np.asarray(r["x"]).ravel()[: self.n_moves], -1.0, 1.0)
            lam_x[i], lam_g[i] = np.asarray(r["lam_x"]).ravel(), np.asarray(r["lam_g"]).ravel()
            st = solver.stats()
            iters.append(int(st["iter_count"]))
            ok.append(bool(st["success"]))
        self.last_solve = dict(nit=iters, success=ok, rows=n, lam_x=lam_x, lam_g=lam_g)
        return out
