"""The MPC's problem and its decision schedule (needle_gym.controllers.mpc): ``shooting_cost`` against the cost
written out from its definition (explicit Euler on eq. 9, stage cost on the reference's value and slope), and the
warm start of a decision that is due at a later time."""

import math

import numpy as np

from needle_gym.controllers import MPC, SinusoidReference
from needle_gym.controllers.mpc import shooting_cost


def _cost_by_hand(a, s0, k, ref, *, u_max, period, substeps, q_x, q_v, r_u, w_terminal, gamma_max, q_gamma):
    """One row's cost, a step at a time: x' = sin b, b' = k sin g, g' = u - k cos g tan b (eq. 9)."""
    h = period / substeps
    x, b, g = s0
    J = period * r_u * sum(ai * ai for ai in a)
    for j in range(len(a) * substeps):
        u = u_max * a[j // substeps]
        x, b, g = x + h * math.sin(b), b + h * k * math.sin(g), g + h * (u - k * math.cos(g) * math.tan(b))
        e, d = x - ref[j][0], math.sin(b) - ref[j][1]  # the slope dx/dz = sin b against the reference's r'
        over = max(abs(g) - gamma_max, 0.0)
        J += h * (q_x * e * e + q_v * d * d + q_gamma * over * over)
    return J + w_terminal * (q_x * e * e + q_v * d * d)


def test_the_shooting_cost_is_its_definition_with_a_moving_reference():
    ctrl = MPC(n_moves=4, substeps=2, period=1.5, reference=SinusoidReference(amplitude=2.0, period=20.0))
    rng = np.random.default_rng(0)
    a = rng.uniform(-0.9, 0.9, (3, 4))
    s0 = np.array([[-3.0, 0.07, 0.26], [1.0, -0.2, 1.2], [0.5, 0.1, -1.25]])
    k = np.array([1 / 122, 1 / 80, 1 / 200])
    ref = ctrl._ref(np.array([0.0, 4.0, 9.0]))
    assert np.max(np.abs(ref[:, :, 1])) > 0.1  # the reference's slope is far from 0
    kw = ctrl._cost_kwargs()
    J, _ = shooting_cost(a, s0, k, ref, **kw)
    want = [_cost_by_hand(a[i], s0[i], k[i], ref[i], **kw) for i in range(3)]
    np.testing.assert_allclose(J, want, rtol=1e-12)


def test_a_decision_due_later_starts_from_the_last_plan_even_with_a_period_under_the_time_tolerance():
    """A due decision at a time not before the last one starts from the last plan shifted by one move; only a
    time earlier than the last decision (a new episode without reset) starts from zero. Here the decision period
    (1e-6 s) is shorter than the controller's time tolerance, so every call at a later time is due."""
    ctrl = MPC(period=1e-6, n_moves=3, solver="ipopt")
    starts, lams = [], []
    real = ctrl._solve

    def spy(s, t, k, a0, lam=None):
        starts.append(a0.copy())
        lams.append(lam)
        return real(s, t, k, a0, lam)

    ctrl._solve = spy
    ctrl.reset(1)
    s = np.array([[-0.05, 0.0, 0.0]])
    ctrl(s, 0.0)
    # over a 3 us horizon no move changes the cost but its effort: the optimum is 0, so a plan is set by hand
    ctrl._plan[:] = plan = np.array([[0.3, -0.2, 0.1]])
    ctrl(s, 0.5e-6)  # later, within the tolerance of the last decision's time
    assert np.all(starts[0] == 0.0)
    np.testing.assert_array_equal(starts[1], np.concatenate([plan[:, 1:], plan[:, -1:]], axis=1))
    ctrl(s, 5e-6)
    ctrl(s, 0.0)  # earlier than the last decision by more than the tolerance: a cold start
    assert len(starts) == 4 and np.all(starts[3] == 0.0)
    # IPOPT's multipliers: none at the first decision and after going back in time, the last ones otherwise
    assert np.isnan(lams[0][0]).all() and np.isnan(lams[3][1]).all()
    assert np.isfinite(lams[1][0]).all() and np.isfinite(lams[2][1]).all()
