"""Nonlinear model-predictive control of the bevel-tip needle on the reduced model (eq. 9), batched over rows.

Model (eq. 9, insertion speed u1 = 1 mm/s, curvature k)::

    dx/dt = sin(beta),  dbeta/dt = k sin(gamma),  dgamma/dt = -k cos(gamma) tan(beta) + u

Rate and horizon (:data:`MPC_DEFAULTS`): a decision every ``period`` = 1 s (20 env steps of 0.05 s), a horizon
of ``n_moves`` = 30 moves of 1 s (30 s), Euler steps of h = 0.5 s. Every ``period`` seconds each row solves,
from its current state (estimate) ``s0`` at time ``t``::

    min over a_0..a_{N-1} in [-1, 1]:
        J = sum_j h l(s_j, t + j h) + w_T (q_x e_M^2 + q_v d_M^2) + period r_u sum_m a_m^2
    l = q_x e^2 + q_v d^2 + q_gamma max(0, |gamma| - gamma_max)^2,   e = x - r,  d = sin(beta) - r'

with ``u = u_max a`` piecewise constant over N = ``n_moves`` moves of ``period`` s (horizon N period), the model
stepped by explicit Euler with h = period / ``substeps`` (M = N substeps steps), and applies the first move
``u_max a_0`` until its next decision (zero-order hold). ``r, r'`` are the reference and its slope at the
predicted times (``reference(t) -> [r, r', r'', r''']``, :mod:`needle_gym.controllers.references`; None regulates to 0).

Constraints: the input bound ``|u| <= u_max`` is a box on the moves (exact, L-BFGS-B bounds). The curvature
limit: the feedback-linearising coordinate ``z3 = k cos(beta) sin(gamma)`` (eq. 10) can never exceed
``k cos(beta)``, and near ``|gamma| = 90 deg`` eq. 13 is singular and the env terminates at 80 deg; the MPC
plans on the nonlinear model itself, so it sees the limit directly, and the soft constraint
``|gamma| <= gamma_max`` (default 60 deg, a quadratic penalty of weight ``q_gamma``) keeps the plan well away
from 90 deg. beta is not constrained (no penalty; the tracking cost keeps the slope sin(beta) small).

Solvers (``solver=``), by measurement (``needle-gym bench``, section mpc, on the identical problem):

* ``"ipopt"`` (the default): multiple shooting solved to IPOPT's optimum (tolerance 1e-10) through CasADi, row by
  row (:mod:`needle_gym.controllers.mpc_ipopt`): about 15 iterations and 6-11 ms for a cold decision, 5.5
  iterations per decision in closed loop, where each decision starts from the previous primal-dual solution. Its
  plan is the optimum; in a batch each row is solved on its own, so a row's plan does not depend on its batch.
  Solving the rows as one block NLP was tried and is slower (37 iterations for 16 rows: one line search for all).
* ``"lbfgs"``: single shooting with the adjoint (reverse-mode) gradient of the Euler-discretised cost written out
  in numpy, all rows' separable costs summed and minimised jointly by ``scipy.optimize`` L-BFGS-B, warm-started
  from the previous plan shifted by one move. At its cap of ``maxiter = 30`` iterations its plans are 0.8-10 %
  above the optimum and depend on the other rows of the batch (they share the line search); run to convergence
  (``maxiter=5000, pgtol=1e-9``) a row takes about 0.3-0.5 s, 26-60x IPOPT. It was the default until the weights
  were tuned for IPOPT; its own code is the gradient (about 40 lines): neither scipy nor python-control gives the
  adjoint of a batch of independent shooting problems.
* python-control's ``control.optimal.solve_ocp`` (shooting over the 31 input points, SLSQP with finite-difference
  gradients, solve_ivp per cost call) took 154-484 s for one row, stopped at SLSQP's iteration limit
  (``needle_gym.studies.mpc_eval.time_solvers``): not offered.

Decisions: a row re-solves when ``t >= t_last + period`` (up to 1e-6 s for the float sum of env steps),
when ``t`` goes back (a new episode) or at its first call; between decisions it returns the held move, so
the controller must be called with the true time ``t`` (the env's ``info["t"]``). It keeps, per row, the
plan (warm start), the held move and the decision time: ``reset(n)`` forgets them (evaluate calls it); a call
with a batch size other than the stored one resets too.

Certainty equivalence: ``ctrl(states, t, curvature=k_hat)`` plans with ``k = k_hat`` (scalar or (B,)) like
:class:`needle_gym.controllers.FeedbackLinearization`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .base import DEFAULT_U_MAX, K_NOMINAL, check_curvature, check_positive, check_states, check_time
from .references import evaluate_reference

__all__ = ["MPC", "MPC_DEFAULTS", "SOLVERS", "shooting_cost"]

#: the solvers of :class:`MPC`: the batched adjoint with L-BFGS-B, or IPOPT row by row (CasADi)
SOLVERS = ("lbfgs", "ipopt")

#: Tuning of :class:`MPC` (cost weights, horizon, rate): set by hand on the nominal true-state loop from the paper's
#: start, then checked on validation seeds 5000.. only (``needle_gym.studies.mpc_eval.tune_mpc``); never on test seeds.
#: ``gamma_max_deg`` and ``r_u`` tuned for IPOPT (the default solver) by :mod:`needle_gym.studies.mpc_tuning` (grid,
#: rule and record there; a test checks that its winner is this): at the 60 deg of the L-BFGS-B tuning IPOPT's
#: converged plans ended 14 of 30 validation runs on ``breathing`` and 3 on ``tissue-layers`` at the bevel-angle
#: limit, at 45 deg none.
MPC_DEFAULTS = dict(period=1.0, n_moves=30, substeps=2, q_x=1.0, q_v=100.0, r_u=1e-3, w_terminal=10.0,
                    gamma_max_deg=45.0, q_gamma=1e3)

_T_EPS = 1e-6


def _weights(q_x, q_v, r_u, w_terminal, q_gamma) -> tuple[float, ...]:
    out = []
    for name, v in (("q_x", q_x), ("q_v", q_v), ("r_u", r_u), ("w_terminal", w_terminal), ("q_gamma", q_gamma)):
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a finite weight >= 0, got {name}={v!r}") from None
        if not (np.isfinite(f) and f >= 0.0):
            raise ValueError(f"{name} must be a finite weight >= 0, got {name}={v!r}")
        out.append(f)
    if out[0] <= 0.0:
        raise ValueError(f"q_x must be > 0 (the MPC must weight the tracking error), got q_x={q_x!r}")
    return tuple(out)


def shooting_cost(a, s0, k, ref, *, u_max, period, substeps, q_x, q_v, r_u, w_terminal, gamma_max, q_gamma):
    """Cost ``J`` (B,) of the moves ``a`` (B, N) in [-1, 1] from ``s0`` (B, 3) and its gradient dJ/da (B, N).

    ``k``: (B,) curvature; ``ref``: (B, M, 2) ``[r, r']`` at the predicted times ``t + j h``, j = 1..M.
    Forward: explicit Euler on eq. 9; backward: the discrete adjoint ``lam_j = h dl_j/ds + (I + h df/ds)^T
    lam_{j+1}``, ``dJ/du_m = h sum_{j in move m} lam_{j+1}[gamma]`` (checked against finite differences in the
    tests).
    """
    n, nm = a.shape
    m = nm * substeps
    h = period / substeps
    u = u_max * a
    xs, gs = np.empty((m + 1, n)), np.empty((m + 1, n))
    sb, cb, sg, cg = (np.empty((m + 1, n)) for _ in range(4))  # sin/cos of beta, gamma at s_0..s_M
    x, b, g = s0[:, 0].copy(), s0[:, 1].copy(), s0[:, 2].copy()
    for j in range(m + 1):
        xs[j], gs[j] = x, g
        sb[j], cb[j], sg[j], cg[j] = np.sin(b), np.cos(b), np.sin(g), np.cos(g)
        if j < m:
            x, b, g = x + h * sb[j], b + (h * k) * sg[j], g + h * (u[:, j // substeps] - k * cg[j] * sb[j] / cb[j])
    e = xs[1:] - ref[:, :, 0].T
    d = sb[1:] - ref[:, :, 1].T
    over = np.maximum(np.abs(gs[1:]) - gamma_max, 0.0)
    J = h * (q_x * (e * e).sum(0) + q_v * (d * d).sum(0) + q_gamma * (over * over).sum(0))
    J += w_terminal * (q_x * e[-1] ** 2 + q_v * d[-1] ** 2) + period * r_u * (a * a).sum(1)
    # adjoint: dl/ds at steps 1..M (index j-1), the terminal cost added to the last
    lx = 2.0 * h * q_x * e
    lb = 2.0 * h * q_v * d * cb[1:]
    lg = 2.0 * h * q_gamma * over * np.sign(gs[1:])
    lx[-1] += 2.0 * w_terminal * q_x * e[-1]
    lb[-1] += 2.0 * w_terminal * q_v * d[-1] * cb[-1]
    hk = h * k
    # F_j^T entries (j = 1..M-1): dgamma'/dbeta = -k cg / cb^2, dgamma'/dgamma = k sg tan(beta), dbeta'/dgamma = k cg
    f_bx = h * cb
    f_bg = -hk * cg / (cb * cb)
    f_gb = hk * cg
    f_gg = 1.0 + hk * sg * sb / cb
    lam_g = np.empty((m, n))  # lambda_{j+1}[gamma], j = 0..M-1
    mx, mb, mg = lx[-1], lb[-1], lg[-1]  # lambda_M
    for j in range(m - 1, 0, -1):  # lambda_{j+1} known: form lambda_j
        lam_g[j] = mg
        mb, mg = lb[j - 1] + mb + f_bx[j] * mx + f_bg[j] * mg, lg[j - 1] + f_gb[j] * mb + f_gg[j] * mg
        mx = lx[j - 1] + mx
    lam_g[0] = mg
    grad_u = h * lam_g.reshape(nm, substeps, n).sum(1).T
    return J, u_max * grad_u + 2.0 * period * r_u * a


class MPC:
    """Nonlinear MPC on eq. 9 (see the module docstring for the problem, solver, rate and horizon).

    Arguments (keyword-only; defaults :data:`MPC_DEFAULTS`):
        curvature: k of the model, 1/mm (> 0). Default 1/122.
        u_max: input bound |u| <= u_max, rad/s (> 0). Default 0.5 (the env's).
        reference: ``reference(t) -> (..., 4)`` ``[r, r', r'', r''']`` or None (regulate x to 0).
        period: decision period and move length, s (> 0); the first move is held for one period.
        n_moves: moves in the horizon (int >= 1); horizon = n_moves period.
        substeps: Euler steps per move (int >= 1).
        q_x, q_v: weights on (x - r)^2 (1/(mm^2 s)) and (sin(beta) - r')^2; r_u on (u/u_max)^2 per s;
        w_terminal: seconds of stage cost (x, slope) charged at the horizon's end;
        gamma_max_deg, q_gamma: soft bound |gamma| <= gamma_max (deg, in (0, 90)) and its penalty weight.
        maxiter: L-BFGS-B iterations per decision; pgtol: its projected-gradient tolerance (``"lbfgs"`` only).
        solver: ``"ipopt"`` (default: the problem solved row by row by IPOPT through CasADi to its optimum,
            :mod:`needle_gym.controllers.mpc_ipopt`) or ``"lbfgs"`` (the batched adjoint and L-BFGS-B, above).
    """

    def __init__(self, *, curvature: float = K_NOMINAL, u_max: float = DEFAULT_U_MAX,
                 reference: Callable[[np.ndarray], np.ndarray] | None = None,
                 period: float = MPC_DEFAULTS["period"], n_moves: int = MPC_DEFAULTS["n_moves"],
                 substeps: int = MPC_DEFAULTS["substeps"], q_x: float = MPC_DEFAULTS["q_x"],
                 q_v: float = MPC_DEFAULTS["q_v"], r_u: float = MPC_DEFAULTS["r_u"],
                 w_terminal: float = MPC_DEFAULTS["w_terminal"], gamma_max_deg: float = MPC_DEFAULTS["gamma_max_deg"],
                 q_gamma: float = MPC_DEFAULTS["q_gamma"], maxiter: int = 30, pgtol: float = 1e-6,
                 solver: str = "ipopt"):
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(map(repr, SOLVERS))}, got solver={solver!r}")
        self.solver = solver
        self._ipopt = None
        self.curvature = check_positive("curvature", curvature, "a finite nominal curvature > 0 (1/mm)")
        self.u_max = check_positive("u_max", u_max, "a finite rotation speed > 0 rad/s")
        self.period = check_positive("period", period, "a finite decision period > 0 s")
        for name, v in (("n_moves", n_moves), ("substeps", substeps), ("maxiter", maxiter)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {name}={v!r}")
        self.n_moves, self.substeps, self.maxiter = int(n_moves), int(substeps), int(maxiter)
        self.pgtol = check_positive("pgtol", pgtol, "a finite tolerance > 0")
        self.q_x, self.q_v, self.r_u, self.w_terminal, self.q_gamma = _weights(q_x, q_v, r_u, w_terminal, q_gamma)
        gm = check_positive("gamma_max_deg", gamma_max_deg, "an angle in (0, 90) deg")
        if gm >= 90.0:
            raise ValueError(f"gamma_max_deg must be an angle in (0, 90) deg, got gamma_max_deg={gamma_max_deg!r}")
        self.gamma_max = float(np.radians(gm))
        if reference is not None and not callable(reference):
            raise ValueError(
                f"reference must be None or a callable reference(t) -> [r, r', r'', r'''], got {reference!r}")
        self.reference = reference
        self.last_solve: dict = {}
        self.reset(0)

    @property
    def horizon(self) -> float:
        """Prediction horizon, s."""
        return self.n_moves * self.period

    def reset(self, batch_size: int) -> None:
        """Forget the plans, held moves and decision times; prepare for ``batch_size`` rows."""
        if isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 0:
            raise ValueError(f"batch_size must be an integer >= 0, got batch_size={batch_size!r}")
        n = int(batch_size)
        self._plan = np.zeros((n, self.n_moves))
        self._u = np.zeros(n)
        self._t_last = np.full(n, np.nan)
        self._lam = None  # IPOPT: the rows' last multipliers (lam_x, lam_g), built at the first solve

    def _cost_kwargs(self) -> dict:
        return dict(u_max=self.u_max, period=self.period, substeps=self.substeps, q_x=self.q_x, q_v=self.q_v,
                    r_u=self.r_u, w_terminal=self.w_terminal, gamma_max=self.gamma_max, q_gamma=self.q_gamma)

    def _ref(self, t: np.ndarray) -> np.ndarray:
        m = self.n_moves * self.substeps
        tj = t[:, None] + (self.period / self.substeps) * np.arange(1, m + 1)
        if self.reference is None:
            return np.zeros(tj.shape + (2,))
        return evaluate_reference(self.reference, tj.ravel())[:, :2].reshape(tj.shape + (2,))

    def plan(self, states, t=0.0, curvature=None, warm=None) -> np.ndarray:
        """Solve the problem for ``states`` (B, 3) at ``t``; return the optimal moves ``u`` (B, n_moves), rad/s.

        Stateless (does not touch the held moves). ``warm``: initial moves in rad/s (B, n_moves), default 0.
        """
        s = check_states(states)
        n = s.shape[0]
        tt = check_time(t, n)
        k = np.broadcast_to(self.curvature if curvature is None else check_curvature(curvature, n), (n,))
        a0 = np.zeros((n, self.n_moves)) if warm is None else np.clip(np.asarray(warm, float) / self.u_max, -1, 1)
        return self.u_max * self._solve(s, tt, np.asarray(k, dtype=np.float64), a0)

    def _solve(self, s, t, k, a0, lam=None) -> np.ndarray:
        n, nm = a0.shape
        ref, kw = self._ref(t), self._cost_kwargs()
        if self.solver == "ipopt":
            a = self._planner().solve(s, k, ref, a0, lam)
            self.last_solve = dict(self._ipopt.last_solve)
            return a

        def fun(flat):
            J, g = shooting_cost(flat.reshape(n, nm), s, k, ref, **kw)
            return float(J.sum()), g.ravel()

        from scipy.optimize import minimize  # (imported at the first solve: SciPy's optimize takes 0.3-0.5 s)

        res = minimize(fun, a0.ravel(), jac=True, method="L-BFGS-B", bounds=[(-1.0, 1.0)] * (n * nm),
                       options=dict(maxiter=self.maxiter, gtol=self.pgtol, ftol=1e-12, maxcor=20))
        self.last_solve = dict(nit=int(res.nit), nfev=int(res.nfev), success=bool(res.success), rows=n)
        return np.clip(res.x.reshape(n, nm), -1.0, 1.0)

    def _planner(self):
        """The IPOPT planner of this controller's problem, built at its first use (CasADi's NLP takes ~0.2 s)."""
        if self._ipopt is None:
            from .mpc_ipopt import IpoptPlanner

            self._ipopt = IpoptPlanner(self.n_moves, self._cost_kwargs())
        return self._ipopt

    def _warm_multipliers(self, idx: np.ndarray, fresh: np.ndarray):
        """IPOPT: the multipliers of rows ``idx``'s last solutions shifted by one move (NaN for ``fresh`` rows, which
        start cold); None for L-BFGS-B."""
        if self.solver != "ipopt":
            return None
        planner = self._planner()
        if self._lam is None:
            n = self._u.shape[0]
            self._lam = (np.full((n, planner.n_lam_x), np.nan), np.full((n, planner.n_lam_g), np.nan))
        lx, lg = planner.shift(self._lam[0][idx], self._lam[1][idx])
        lx[fresh], lg[fresh] = np.nan, np.nan
        return lx, lg

    def __call__(self, states, t=0.0, curvature=None) -> np.ndarray:
        """Rotation speeds ``u`` (B,) rad/s: re-plan the rows whose decision is due, hold the others' move."""
        s = check_states(states)
        n = s.shape[0]
        tt = check_time(t, n)
        k = np.broadcast_to(self.curvature if curvature is None else check_curvature(curvature, n), (n,))
        if self._u.shape[0] != n:
            self.reset(n)
        with np.errstate(invalid="ignore"):
            due = ~(tt < self._t_last + self.period - _T_EPS) | (tt < self._t_last - _T_EPS)
        due |= np.isnan(self._t_last)
        if due.any():
            idx = np.flatnonzero(due)
            fresh = np.isnan(self._t_last[idx]) | (tt[idx] < self._t_last[idx] - _T_EPS)
            warm = np.concatenate([self._plan[idx, 1:], self._plan[idx, -1:]], axis=1)
            warm[fresh] = 0.0
            lam = self._warm_multipliers(idx, fresh)
            a = self._solve(s[idx], tt[idx], np.asarray(k[idx], dtype=np.float64), warm, lam)
            self._plan[idx], self._u[idx], self._t_last[idx] = a, self.u_max * a[:, 0], tt[idx]
            if self.solver == "ipopt":
                self._lam[0][idx], self._lam[1][idx] = self.last_solve["lam_x"], self.last_solve["lam_g"]
        return self._u.copy()

    def __repr__(self) -> str:
        return (f"MPC(curvature={self.curvature!r}, u_max={self.u_max!r}, period={self.period!r}, "
                f"n_moves={self.n_moves}, substeps={self.substeps}, q_x={self.q_x}, q_v={self.q_v}, r_u={self.r_u}, "
                f"w_terminal={self.w_terminal}, gamma_max_deg={np.degrees(self.gamma_max):g}, q_gamma={self.q_gamma}, "
                f"reference={self.reference!r}, solver={self.solver!r})")
