"""``time_solvers`` (needle_gym.studies.mpc_eval) hands python-control the MPC's own problem: the dynamics of
eq. 9, the stage and terminal costs of ``shooting_cost``, the input bound; and reports the MPC's first move. On a
short horizon (3 moves) so that python-control solves it in a few hundredths of a second."""

import functools

import control
import control.optimal
import numpy as np

import needle_gym.controllers as controllers
from needle_gym.studies.mpc_eval import time_solvers


def test_time_solvers_poses_the_mpcs_problem_to_python_control(monkeypatch):
    short = functools.partial(controllers.MPC, n_moves=3)
    monkeypatch.setattr(controllers, "MPC", short)
    posed = []
    real = control.optimal.solve_ocp

    def spy(sys, tp, x0, cost, constraints, **kw):
        posed.append((sys, tp, x0, cost, constraints, kw))
        return real(sys, tp, x0, cost, constraints, **kw)

    monkeypatch.setattr(control.optimal, "solve_ocp", spy)
    x0 = (-0.05, 0.0, 0.0)  # a start whose first two moves differ, neither at the bound
    out = time_solvers(x0=x0, rows=1)
    ((sys, tp, x0_given, cost, constraints, kw),) = posed
    mpc = short()
    assert (sys.nstates, sys.ninputs, sys.noutputs) == (3, 1, 3) and list(x0_given) == list(x0)
    np.testing.assert_allclose(tp, [0.0, 1.0, 2.0, 3.0])  # the horizon, one point per move
    rng = np.random.default_rng(0)
    k, q_x, q_v, w = mpc.curvature, mpc.q_x, mpc.q_v, mpc.w_terminal
    for _ in range(5):
        x, u = rng.normal(size=3) * [1.0, 0.3, 0.5], rng.normal(size=1) * 0.3
        b, g = x[1], x[2]
        # eq. 9: x' = sin b, b' = k sin g, g' = u - k cos g tan b (the needle's speed 1 mm/s)
        np.testing.assert_allclose(sys.updfcn(0.0, x, u, {}), [np.sin(b), k * np.sin(g), u[0] - k * np.cos(g)
                                                                 * np.tan(b)], rtol=1e-12)
        stage = q_x * x[0] ** 2 + q_v * np.sin(b) ** 2 + mpc.r_u * (u[0] / mpc.u_max) ** 2  # |g| < gamma_max
        assert np.isclose(cost(x, u), stage, rtol=1e-12)
        assert np.isclose(kw["terminal_cost"](x, u), w * (q_x * x[0] ** 2 + q_v * np.sin(b) ** 2), rtol=1e-12)
    assert abs(out["control_optimal_u0"]) <= mpc.u_max * (1 + 1e-9)  # python-control kept the input bound
    s = np.asarray([x0], dtype=np.float64)
    assert out["mpc_u0"] == float(mpc.plan(s, 0.0)[0, 0])
    assert out["mpc_1_rows_nit"] >= 1 and out["mpc_1_rows_s"] > 0.0

