"""``MPC(solver="ipopt")``: the CasADi/IPOPT formulation is the problem of ``shooting_cost`` (checked by two
independent solvers and by the optimality conditions of ``shooting_cost``'s own gradient), warm starts save
iterations, and it steers the closed loop."""

import numpy as np
import pytest

from needle_gym.controllers import K_NOMINAL, MPC, SinusoidReference, reset_controller
from needle_gym.controllers.mpc import shooting_cost
from needle_gym.plant import kinematics as dynamics

DEG = np.pi / 180.0
#: rows: the paper's start, far starts, a start where the |gamma| penalty is active at once
STARTS = np.array([[-3.0, 4 * DEG, 15 * DEG], [-6.0, 0.0, 0.0], [2.0, -10 * DEG, 70 * DEG], [0.5, 5 * DEG, -40 * DEG]])
K = np.array([K_NOMINAL, 1 / 80, 1 / 200, K_NOMINAL])


def _costs(ctrl, u, t=3.0):
    J, g = shooting_cost(u / ctrl.u_max, STARTS, K, ctrl._ref(np.full(len(STARTS), t)), **ctrl._cost_kwargs())
    return J, g


@pytest.mark.parametrize("gamma_max_deg", [45.0, 60.0])
def test_ipopt_reaches_the_optimum_that_lbfgs_approaches_when_run_to_convergence(gamma_max_deg):
    """IPOPT's moves satisfy the optimality conditions of ``shooting_cost`` at the default 45 deg (where the soft
    bound on gamma is active on the third row) and at 60 deg; at 60 deg L-BFGS-B, run long on each row, gets within
    1e-3 of IPOPT's cost and no lower (at 45 deg it stops 9 % above on the third row: not a reference there)."""
    ref = SinusoidReference(amplitude=1.0, period=40.0)
    ip = MPC(solver="ipopt", reference=ref, gamma_max_deg=gamma_max_deg)
    u_ip = ip.plan(STARTS, 3.0, curvature=K)
    J_ip, g_ip = _costs(ip, u_ip)
    assert all(ip.last_solve["success"])
    if gamma_max_deg == 60.0:
        lb = MPC(solver="lbfgs", reference=ref, maxiter=5000, pgtol=1e-9, gamma_max_deg=gamma_max_deg)
        u_lb = np.vstack([lb.plan(STARTS[i:i + 1], 3.0, curvature=K[i:i + 1]) for i in range(len(STARTS))])
        J_lb, _ = _costs(ip, u_lb)
        assert np.all(J_ip <= J_lb * (1 + 1e-9)) and np.all(J_lb - J_ip <= 1e-3 * J_ip)
    # optimality of shooting_cost's own gradient at IPOPT's moves: zero inside the box, pushing outward on a bound
    a = u_ip / ip.u_max
    inside = np.abs(a) < 1 - 1e-6
    assert np.all(np.abs(g_ip[inside]) < 1e-5 * max(1.0, np.abs(g_ip).max()))
    assert np.all(g_ip[~inside] * np.sign(a[~inside]) <= 1e-6)


def test_a_warm_start_saves_iterations_and_reaches_the_same_optimum():
    """In closed loop (the paper's start, 12 decisions): each decision started from the previous primal-dual solution
    takes fewer iterations, summed, than one started from the shifted moves and states alone (``plan(warm=)``), which
    takes fewer than a cold start, and all three reach the same cost."""
    ctrl = MPC(solver="ipopt")
    reset_controller(ctrl, 1)
    s = STARTS[:1].copy()
    nit = {"dual": 0, "primal": 0, "cold": 0}
    for i in range(12 * 20):
        t = i * 0.05
        if i % 20 == 0 and i:
            shifted = np.concatenate([ctrl._plan[:, 1:], ctrl._plan[:, -1:]], axis=1) * ctrl.u_max
            primal, cold = MPC(solver="ipopt"), MPC(solver="ipopt")
            u_p = primal.plan(s, t, warm=shifted)
            u_c = cold.plan(s, t)
            nit["primal"] += primal.last_solve["nit"][0]
            nit["cold"] += cold.last_solve["nit"][0]
        u = ctrl(s, t)
        if i % 20 == 0 and i:
            nit["dual"] += ctrl.last_solve["nit"][0]
            tt = np.full(1, t)
            J = [shooting_cost(v / ctrl.u_max, s, K[:1], ctrl._ref(tt), **ctrl._cost_kwargs())[0][0]
                 for v in (ctrl._plan * ctrl.u_max, u_p, u_c)]
            assert max(J) - min(J) <= 1e-8 * min(J)
            assert ctrl.last_solve["success"] == [True]
        s = dynamics.step_reduced(s, K_NOMINAL, u, 0.05, substeps=1)
    assert nit["dual"] < 0.8 * nit["primal"] and nit["primal"] < nit["cold"], nit


def test_an_unknown_solver_is_refused_by_name():
    with pytest.raises(ValueError, match=r"solver must be one of 'lbfgs', 'ipopt', got solver='cvx'"):
        MPC(solver="cvx")
