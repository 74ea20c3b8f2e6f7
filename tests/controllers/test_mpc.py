"""needle_gym.controllers.MPC: adjoint gradient vs finite differences, the closed loop of the defaults (IPOPT) on the
true state (regulation from the paper's start, no termination from x0 = -6 mm), the input bound, batch = rows
(L-BFGS-B, whose rows share the optimiser), the decision schedule, errors. L-BFGS-B's plans are checked against
IPOPT's optimum in test_mpc_ipopt.py."""

import numpy as np
import pytest

from needle_gym.controllers import K_NOMINAL, MPC, SinusoidReference, reset_controller
from needle_gym.controllers.mpc import shooting_cost
from needle_gym.plant import kinematics as dynamics

DEG = np.pi / 180.0
PAPER_START = [-3.0, 4 * DEG, 15 * DEG]
DT, T_END = 0.05, 80.0
#: rows of the closed loop: the paper's start, then x0 = -6 mm with the paper's angles and three others
STARTS = np.array([PAPER_START, [-6.0, 4 * DEG, 15 * DEG], [-6.0, 0.0, 0.0], [-6.0, -5 * DEG, -30 * DEG],
                   [-6.0, 8 * DEG, 45 * DEG]])


@pytest.fixture(scope="module")
def closed_loop():
    """MPC (defaults, u_max 0.5) on the true state of the nominal reduced model (eq. 9, RK4), all rows at once."""
    ctrl = MPC()
    reset_controller(ctrl, len(STARTS))
    s = STARTS.copy()
    xs, gs, us = [], [], []
    for i in range(int(round(T_END / DT))):
        u = ctrl(s, i * DT)
        s = dynamics.step_reduced(s, K_NOMINAL, u, DT, substeps=1)
        xs.append(s[:, 0]), gs.append(s[:, 2]), us.append(u)
    return np.array(xs), np.array(gs), np.array(us), ctrl


def test_gradient_equals_finite_differences():
    rng = np.random.default_rng(3)
    ctrl = MPC(n_moves=6, substeps=3, period=1.5, reference=SinusoidReference(amplitude=1.0, period=40.0))
    n = 4
    a = rng.uniform(-0.9, 0.9, (n, ctrl.n_moves))
    s0 = np.array([[-3.0, 0.07, 0.26], [2.0, -0.2, 1.2], [0.5, 0.1, -1.25], [-1.0, 0.3, 0.9]])  # penalty active
    k = np.array([1 / 122, 1 / 80, 1 / 200, 1 / 122])
    ref = ctrl._ref(np.array([0.0, 3.0, 10.0, 25.0]))
    kw = ctrl._cost_kwargs()
    J, g = shooting_cost(a, s0, k, ref, **kw)
    fd = np.zeros_like(a)
    eps = 1e-6
    for i in range(ctrl.n_moves):
        d = np.zeros_like(a)
        d[:, i] = eps
        fd[:, i] = (shooting_cost(a + d, s0, k, ref, **kw)[0] - shooting_cost(a - d, s0, k, ref, **kw)[0]) / (2 * eps)
    assert np.all(np.abs(g) > 0)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7 * np.max(np.abs(fd)))


def test_regulates_x_from_the_paper_start(closed_loop):
    xs, _, _, _ = closed_loop
    assert abs(xs[-1, 0]) < 0.05  # from 3 mm
    assert np.max(np.abs(xs[-200:, 0])) < 0.1  # over the last 10 s


def test_input_bound_always_holds(closed_loop):
    _, _, us, _ = closed_loop
    assert np.max(np.abs(us)) <= 0.5
    ctrl = MPC(u_max=0.01)
    u = ctrl(np.array([[14.0, 0.5, 1.3], [-14.0, -0.5, -1.3], [0.0, 0.0, 0.0]]), 0.0)
    assert np.all(np.abs(u) <= 0.01) and np.abs(u[:2]).max() > 0.009  # saturates far out, never beyond


def test_no_termination_from_x0_minus_6mm(closed_loop):
    xs, gs, _, _ = closed_loop
    assert np.max(np.abs(gs[:, 1:])) < 80 * DEG
    assert np.max(np.abs(xs[:, 1:])) < 15.0
    assert np.max(np.abs(xs[-1, 1:])) < 0.5  # and it does get there


@pytest.mark.parametrize("kw, atol", [
    (dict(n_moves=15), 1e-9),  # the default, IPOPT: each row solved on its own to its optimum
    # L-BFGS-B run long: the rows share the optimiser, so equal to its tolerance (at 60 deg, where the bound on
    # gamma stays inactive on these rows and 2,000 iterations converge)
    (dict(maxiter=2000, pgtol=1e-9, n_moves=15, solver="lbfgs", gamma_max_deg=60.0), 2e-3 * 0.5)])
def test_batch_equals_rows_one_by_one(kw, atol):
    s = np.array([PAPER_START, [-6.0, 0.0, 0.3], [2.0, -0.05, -0.4]])
    k = np.array([1 / 122, 1 / 100, 1 / 150])
    batch = MPC(**kw).plan(s, [0.0, 5.0, 10.0], curvature=k)
    for i in range(len(s)):
        alone = MPC(**kw).plan(s[i:i + 1], [5.0 * i], curvature=k[i:i + 1])
        np.testing.assert_allclose(batch[i], alone[0], atol=atol)


def test_hold_between_decisions_and_resolve_after_a_reset():
    ctrl = MPC(period=1.0, solver="ipopt")  # converged: a decision equals a fresh solve from the same state
    s = np.array([PAPER_START, [-6.0, 0.0, 0.3]])
    u0 = ctrl(s, 0.0)
    for t in (0.05, 0.5, 0.95):  # held: even a very different state gets the held move
        np.testing.assert_array_equal(ctrl(s + [5.0, 0.0, 0.0], t), u0)
    s2 = s + [3.0, 0.0, 0.0]
    u1 = ctrl(s2, 1.0 - 1e-9)  # the float sum of 20 env steps: a decision, from the new state
    assert u1[0] != u0[0]
    np.testing.assert_allclose(u1, MPC(period=1.0, solver="ipopt").plan(s2, 1.0 - 1e-9)[:, 0], atol=1e-6)
    # time goes back (a new episode in that row only): row 0 re-plans from scratch, row 1 holds
    u2 = ctrl(s, np.array([0.0, 1.5]))
    assert u2[0] == MPC(period=1.0, solver="ipopt")(s[:1], 0.0)[0] and u2[1] == u1[1]
    ctrl.reset(2)
    np.testing.assert_array_equal(ctrl(s, 0.0), u0)


def test_curvature_at_call_time_is_the_controller_built_with_it():
    s = np.array([PAPER_START, [-6.0, 0.0, 0.3]])
    k = np.array([1 / 90, 1 / 200])
    kw = dict(n_moves=15)  # IPOPT, converged: rows do not depend on each other
    u = MPC(**kw)(s, 0.0, curvature=k)
    for i in range(2):
        np.testing.assert_allclose(u[i], MPC(curvature=k[i], **kw)(s[i:i + 1], 0.0)[0], atol=1e-9)
    np.testing.assert_array_equal(MPC()(s, 0.0, curvature=1 / 90), MPC(curvature=1 / 90)(s, 0.0))


@pytest.mark.parametrize("kwargs, name", [
    (dict(u_max=0.0), "u_max"), (dict(u_max=np.inf), "u_max"), (dict(curvature=-1.0), "curvature"),
    (dict(period=0.0), "period"), (dict(n_moves=0), "n_moves"), (dict(n_moves=2.5), "n_moves"),
    (dict(substeps=True), "substeps"), (dict(q_x=0.0), "q_x"), (dict(q_v=-1.0), "q_v"), (dict(r_u=np.nan), "r_u"),
    (dict(gamma_max_deg=90.0), "gamma_max_deg"), (dict(reference=3.0), "reference"), (dict(maxiter=0), "maxiter"),
])
def test_invalid_construction_names_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        MPC(**kwargs)


@pytest.mark.parametrize("states, t, kw, name", [
    (np.array(PAPER_START), 0.0, {}, "states"), (np.array([[np.nan, 0.0, 0.0]]), 0.0, {}, "states"),
    (np.zeros((2, 3)), np.zeros(3), {}, "t"), (np.zeros((1, 3)), np.inf, {}, "t"),
    (np.zeros((2, 3)), 0.0, dict(curvature=-0.01), "curvature"),
    (np.zeros((2, 3)), 0.0, dict(curvature=np.ones(3)), "curvature"),
])
def test_invalid_call_names_the_argument(states, t, kw, name):
    with pytest.raises(ValueError, match=name):
        MPC()(states, t, **kw)
    with pytest.raises(ValueError, match="batch_size"):
        MPC().reset(-1)


def test_mpc_tuning_refuses_test_seeds():
    from needle_gym.studies.mpc_eval import evaluate_mpc, tune_mpc

    for seed, n in ((0, 10), (4999, 2), (5490, 20)):
        with pytest.raises(ValueError, match="validation seeds"):
            tune_mpc({"default": {}}, ["paper-table3"], n_runs=n, seed=seed)
    with pytest.raises(ValueError, match="tuning"):
        evaluate_mpc(["paper-table3"], n_runs=1, tuning="best")


def test_evaluate_mpc_feeds_the_filter_asked_for():
    from needle_gym.studies.evaluate import evaluate_controller
    from needle_gym.studies.mpc_eval import evaluate_mpc
    from needle_gym.studies.settings import Setting

    st = Setting("short", "outliers-dropouts", env_kwargs={"max_time": 4.0})
    got = {f: evaluate_mpc([st], 2, 0, with_fl=False, filter=f, n_moves=3)["short"]["mpc"]["rmse_mm"]
           for f in ("robust-ukf", None)}
    ref = evaluate_controller(MPC(n_moves=3), n_runs=2, seed=0, **{**st.env(), "filter": "robust-ukf"})["rmse_mm"]
    asvd = evaluate_controller(MPC(n_moves=3), n_runs=2, seed=0, **st.env())["rmse_mm"]  # the settings' ASVD-UKF
    assert got["robust-ukf"] == ref and got[None] == asvd and ref != asvd
    with pytest.raises(ValueError, match="filter must be"):
        evaluate_mpc([st], 2, 0, filter="kalman")
