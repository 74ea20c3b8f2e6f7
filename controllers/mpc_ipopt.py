"""The MPC problem of :mod:`needle_gym.controllers.mpc`, solved by IPOPT through CasADi (``MPC(solver="ipopt")``).

The same problem as :func:`~needle_gym.controllers.mpc.shooting_cost`: eq. 9 stepped by explicit Euler with
h = period / substeps, the moves ``a`` in [-1, 1] held over ``substeps`` steps each, the same stage, terminal and
effort costs and the soft bound on |gamma|. Written as multiple shooting: the decision variables are the N moves
and the M = N substeps predicted states, tied by the Euler steps as equality constraints, so that IPOPT's exact
Hessian (CasADi's automatic differentiation) is sparse. One NLP is built per controller and solved row after row
with each row's state, curvature and reference as parameters, warm-started from the previous plan (shifted by one
move) and the states it predicts.

Why this engine: CasADi with IPOPT is the solver under do-mpc and acados' users, a well-kept package with IPOPT
inside its wheel; on one row it converges to the optimum in about 20 iterations and 9 ms, where the batched
L-BFGS-B of :class:`~needle_gym.controllers.mpc.MPC` needs about 250 iterations and half a second to get within
1e-3 (measured by ``needle-gym bench``, section mpc). CasADi is imported only here, when the solver is built
(the ``mpc`` extra).
"""

from __future__ import annotations

import numpy as np

__all__ = ["IpoptPlanner", "import_casadi"]


def _euler_step(x, b, g, u, k, h, sin, cos):
    """One explicit Euler step of eq. 9 (the step of ``shooting_cost``), in CasADi's symbols or in floats."""
    return x + h * sin(b), b + h * k * sin(g), g + h * (u - k * cos(g) * sin(b) / cos(b))


def import_casadi():
    """The casadi module, or an ``ImportError`` naming the ``mpc`` extra."""
    try:
        import casadi
    except ImportError as err:  # pragma: no cover - the mpc extra is installed by make venv
        raise ImportError("MPC(solver='ipopt') needs CasADi: pip install 'needle-gym[mpc]'") from err
    return casadi


class IpoptPlanner:
    """One MPC problem (the weights of ``cost_kwargs``, ``n_moves`` moves) as a CasADi NLP solved by IPOPT.

    ``cost_kwargs``: what :func:`~needle_gym.controllers.mpc.shooting_cost` takes besides the moves, state,
    curvature and reference (``u_max, period, substeps, q_x, q_v, r_u, w_terminal, gamma_max, q_gamma``).
    ``tol``: IPOPT's convergence tolerance; ``max_iter``: its iteration cap."""

    def __init__(self, n_moves: int, cost_kwargs: dict, *, tol: float = 1e-10, max_iter: int = 500):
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
                "ipopt.max_iter": int(max_iter)}
        self._solver = ca.nlpsol("needle_mpc", "ipopt", nlp, opts)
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

    def solve(self, s, k, ref, a0) -> np.ndarray:
        """The optimal moves (B, N) in [-1, 1] for the rows' states ``s`` (B, 3), curvatures ``k`` (B,),
        references ``ref`` (B, M, 2) and warm starts ``a0`` (B, N); each row solved on its own."""
        out, iters, ok = np.empty_like(a0), [], []
        for i in range(s.shape[0]):
            p = np.concatenate([s[i], [k[i]], ref[i, :, 0], ref[i, :, 1]])
            x0 = np.concatenate([a0[i], self._rollout(s[i], k[i], a0[i]).ravel()])
            r = self._solver(x0=x0, p=p, lbx=self._lbx, ubx=self._ubx, lbg=0.0, ubg=0.0)
            out[i] = np.clip(np.asarray(r["x"]).ravel()[: self.n_moves], -1.0, 1.0)
            st = self._solver.stats()
            iters.append(int(st["iter_count"]))
            ok.append(bool(st["success"]))
        self.last_solve = dict(nit=iters, success=ok, rows=s.shape[0])
        return out
