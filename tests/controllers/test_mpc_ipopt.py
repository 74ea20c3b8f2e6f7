"""``MPC(solver="ipopt")``: the CasADi/IPOPT formulation is the problem of ``shooting_cost`` (checked by two
independent solvers and by the optimality conditions of ``shooting_cost``'s own gradient), warm starts save
iterations, and it steers the closed loop."""

import numpy as np
import pytest

from needle_gym.controllers import K_NOMINAL, MPC, SinusoidReference, reset_controller
from needle_gym.controllers.mpc import shooting_cost
from needle_gym.plant import kinematics as dynamics

pytest.importorskip("casadi")

DEG = np.pi / 180.0
#: rows: the paper's start, far starts, a start where the |gamma| penalty is active at once
STARTS = np.array([[-3.0, 4 * DEG, 15 * DEG], [-6.0, 0.0, 0.0], [2.0, -10 * DEG, 70 * DEG], [0.5, 5 * DEG, -40 * DEG]])
K = np.array([K_NOMINAL, 1 / 80, 1 / 200, K_NOMINAL])


def _costs(ctrl, u, t=3.0):
    J, g = shooting_cost(u / ctrl.u_max, STARTS, K, ctrl._ref(np.full(len(STARTS), t)), **ctrl._cost_kwargs())
    return J, g


def test_ipopt_reaches_the_optimum_that_lbfgs_approaches_when_run_to_convergence():
    ref = SinusoidReference(amplitude=1.0, period=40.0)
    ip = MPC(solver="ipopt", reference=ref)
    lb = MPC(solver="lbfgs", reference=ref, maxiter=5000, pgtol=1e-9)
    u_ip = ip.plan(STARTS, 3.0, curvature=K)
    u_lb = np.vstack([lb.plan(STARTS[i:i + 1], 3.0, curvature=K[i:i + 1]) for i in range(len(STARTS))])
    J_ip, g_ip = _costs(ip, u_ip)
    J_lb, _ = _costs(ip, u_lb)
    assert all(ip.last_solve["success"])
    assert np.all(J_ip <= J_lb * (1 + 1e-9)) and np.all(J_lb - J_ip <= 1e-3 * J_ip)
    # optimality of shooting_cost's own gradient at IPOPT's moves: zero inside the box, pushing outward on a bound
    a = u_ip / ip.u_max
    inside = np.abs(a) < 1 - 1e-6
    assert np.all(np.abs(g_ip[inside]) < 1e-5 * max(1.0, np.abs(g_ip).max()))
    assert np.all(g_ip[~inside] * np.sign(a[~inside]) <= 1e-6)


def test_a_warm_start_saves_iterations():
    ctrl = MPC(solver="ipopt")
    reset_controller(ctrl, 1)
    s = STARTS[:1].copy()
    ctrl(s, 0.0)
    cold = ctrl.last_solve["nit"][0]
    for i in range(1, 21):  # one period of 20 env steps, then the decision from the shifted plan
        s = dynamics.step_reduced(s, K_NOMINAL, ctrl(s, i * 0.05), 0.05, substeps=1)
    assert ctrl.last_solve["nit"][0] < cold
    fresh = MPC(solver="ipopt")
    fresh.plan(s, 1.0)
    assert ctrl.last_solve["nit"][0] < fresh.last_solve["nit"][0]


def test_it_regulates_from_the_paper_start_and_from_minus_6_mm_within_the_bounds():
    """The closed loop of test_mpc.py's L-BFGS-B MPC, with the same criteria: 80 s on the nominal model."""
    ctrl = MPC(solver="ipopt")
    reset_controller(ctrl, 2)
    s = STARTS[:2].copy()
    us, gs = [], []
    for i in range(int(80.0 / 0.05)):
        u = ctrl(s, i * 0.05)
        us.append(u)
        s = dynamics.step_reduced(s, K_NOMINAL, u, 0.05, substeps=1)
        gs.append(s[:, 1:])
    assert np.all(np.abs(np.array(us)) <= ctrl.u_max + 1e-12) and np.max(np.abs(np.array(gs))) < 80 * DEG
    assert abs(s[0, 0]) < 0.05 and abs(s[1, 0]) < 0.5


def test_an_unknown_solver_is_refused_by_name():
    with pytest.raises(ValueError, match=r"solver must be one of 'lbfgs', 'ipopt', got solver='cvx'"):
        MPC(solver="cvx")
