"""The curvature-limit-aware FL (controllers/bounded_fl.py): far starts do not terminate, the z3 demand bound holds
on the nominal model (an RK4 integration of eq. 9 as the reference), near the reference it is FL bit for bit,
input validation."""

import numpy as np
import pytest

from needle_gym.controllers import K_NOMINAL, BoundedFeedbackLinearization, FeedbackLinearization, SinusoidReference
from needle_gym.controllers.needle import to_z


def _terminations(ctrl, n_runs=200):
    from needle_gym.studies.evaluate import evaluate_controller
    from needle_gym.studies.settings import get_setting

    s = get_setting("x0 = -6 mm")
    return evaluate_controller(ctrl, n_runs=n_runs, seed=5000, **s.env("state"))


def test_never_terminates_from_minus_6_mm_on_the_true_state():
    r = _terminations(BoundedFeedbackLinearization())
    assert r["n_runs"] == 200 and r["terminated"] == 0
    assert r["final_abs_err_mm"] < 0.3  # and it converges (plain FL's RMSE here is 14.8 mm)


def test_plain_fl_fails_the_same_check():
    """The check above is not vacuous: plain FL (the same gain) terminates in every run from -6 mm."""
    assert _terminations(FeedbackLinearization(), n_runs=50)["terminated"] > 25


def _simulate(ctrl, x0s, t_end=250.0, dt=0.1):
    """Eq. 9 with the nominal curvature, batched, classic RK4 (fixed step): states (steps + 1, B, 3)."""
    k = K_NOMINAL

    def f(s, t):
        return np.column_stack([np.sin(s[:, 1]), k * np.sin(s[:, 2]),
                                -k * np.cos(s[:, 2]) * np.tan(s[:, 1]) + ctrl(s, t)])

    s = np.array([[x0, np.radians(4.0), np.radians(15.0)] for x0 in x0s])
    out = [s]
    for i in range(int(round(t_end / dt))):
        t = i * dt
        k1 = f(s, t)
        k2 = f(s + 0.5 * dt * k1, t + 0.5 * dt)
        k3 = f(s + 0.5 * dt * k2, t + 0.5 * dt)
        k4 = f(s + dt * k3, t + dt)
        s = s + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(s)
    return np.array(out)


def test_z3_stays_within_the_bounded_demand_on_the_nominal_model():
    """eq. 9 with the nominal curvature: z3 is a first-order lag of the bounded demand, so
    |z3| <= max(|z3(0)|, rho k) and gamma stays below asin(rho / cos beta); every run converges to x = 0."""
    rho = 0.5
    traj = _simulate(BoundedFeedbackLinearization(rho=rho), (-6.0, -12.0, 8.0))
    z = to_z(traj.reshape(-1, 3), K_NOMINAL).reshape(traj.shape)
    bound = np.maximum(np.abs(z[0, :, 2]), rho * K_NOMINAL)
    assert np.all(np.abs(z[:, :, 2]).max(axis=0) <= bound * (1 + 1e-3))
    assert np.degrees(np.abs(traj[:, :, 2]).max()) < 31.0
    assert np.all(np.abs(traj[-1, :, 0]) < 1e-3)


def test_plain_fl_breaks_the_z3_bound_from_far():
    traj = _simulate(FeedbackLinearization(), (-6.0,), t_end=20.0)
    z = to_z(traj[:, 0], K_NOMINAL)
    assert np.abs(z[:, 2]).max() > 0.9 * K_NOMINAL


@pytest.mark.parametrize("design", [{}, {"poles": (-0.05, -0.1, -0.2)}, {"Q": np.diag([1e-4, 1e-2, 1.0])}])
def test_equals_fl_bit_for_bit_near_the_reference(design):
    rng = np.random.default_rng(3)
    n = 400
    states = np.column_stack([rng.normal(0, 0.02, n), rng.normal(0, 0.004, n), rng.normal(0, 0.02, n)])
    t = rng.uniform(0, 100, n)
    k = rng.uniform(0.006, 0.01, n)
    ref = SinusoidReference(amplitude=0.05, period=60.0)
    for kw in ({}, {"reference": ref}):
        fl, bfl = FeedbackLinearization(**design, **kw), BoundedFeedbackLinearization(**design, **kw)
        a, b = fl.compute(states, t), bfl.compute(states, t)
        k0, k1, k2 = fl.K[0]
        e = to_z(states, K_NOMINAL) - (0.0 if not kw else ref(t)[:, :3])
        assert np.all(np.abs(-(k0 * e[:, 0] + k1 * e[:, 1]) / k2 + (0.0 if not kw else ref(t)[:, 2]))
                      < 0.5 * 0.006 * np.cos(states[:, 1]))  # every row inside the bound, also at k = 0.006
        np.testing.assert_array_equal(a.u, b.u)
        np.testing.assert_array_equal(a.v, b.v)
        np.testing.assert_array_equal(fl(states, t, curvature=k), bfl(states, t, curvature=k))


def test_saturated_outer_loop_matches_the_cascade_formula():
    """Far from the reference: v = -k2 (z3 - sat(w_lin, rho k cos beta)), computed here from K independently."""
    bfl = BoundedFeedbackLinearization(rho=0.4)
    states = np.array([[-6.0, 0.05, 0.2], [10.0, -0.1, 0.0], [0.01, 0.0, 0.0]])
    k = 0.009
    out = bfl.compute(states, 0.0, curvature=k)
    k0, k1, k2 = bfl.K[0]
    z = to_z(states, k)
    w_lin = -(k0 * z[:, 0] + k1 * z[:, 1]) / k2
    lim = 0.4 * k * np.cos(states[:, 1])
    np.testing.assert_allclose(out.v, -k2 * (z[:, 2] - np.clip(w_lin, -lim, lim)), rtol=1e-12, atol=1e-15)
    assert np.all(np.abs(w_lin[:2]) > lim[:2]) and abs(w_lin[2]) < lim[2]  # the first two saturate, the last not
    np.testing.assert_allclose(out.u, np.clip((k * k * np.sin(states[:, 1]) + out.v) /
                                              (k * np.cos(states[:, 1]) * np.cos(states[:, 2])), -0.5, 0.5))


@pytest.mark.parametrize("rho", [0.0, 1.0, 1.5, -0.2, float("nan"), "a", None])
def test_rho_validation(rho):
    with pytest.raises(ValueError, match="rho"):
        BoundedFeedbackLinearization(rho=rho)


def test_input_validation_is_fl_s():
    bfl = BoundedFeedbackLinearization()
    with pytest.raises(ValueError, match="states"):
        bfl(np.zeros(3), 0.0)
    with pytest.raises(ValueError, match="states must be finite"):
        bfl(np.array([[np.nan, 0, 0]]), 0.0)
    with pytest.raises(ValueError, match="curvature"):
        bfl(np.zeros((2, 3)), 0.0, curvature=np.array([0.01, -1.0]))
    with pytest.raises(ValueError, match="t must"):
        bfl(np.zeros((2, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="poles"):
        BoundedFeedbackLinearization(poles=(0.1, -0.1, -0.1))
    with pytest.raises(ValueError, match="u_max"):
        BoundedFeedbackLinearization(u_max=0.0)
    assert "rho=0.5" in repr(bfl) and repr(bfl).startswith("BoundedFeedbackLinearization(")
