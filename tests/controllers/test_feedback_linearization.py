"""Feedback linearisation (eqs. 10-14, corrected): exactness against python-control, the derivation, the design."""

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from needle_gym.controllers import (
    DEFAULT_POLES,
    K_NOMINAL,
    FeedbackLinearization,
    SinusoidReference,
    linear_model,
    outer_loop_gain,
    z_coordinates,
)
from needle_gym.plant import kinematics as dynamics

S0 = np.array([-3.0, np.deg2rad(4.0), np.deg2rad(15.0)])  # the paper's start state
A = np.diag([1.0, 1.0], k=1)
B = np.array([[0.0], [0.0], [1.0]])


def simulate_true_state_loop(ctrl, t_end, t_eval, kappa=dynamics.K_NOMINAL):
    """Nonlinear plant (eq. 9) with the controller evaluated inside the ODE right-hand side."""

    def rhs(t, s):
        u = ctrl(s[None, :], t)[0]
        return np.array(dynamics.reduced_rates(s, kappa, u))

    sol = solve_ivp(rhs, (0.0, t_end), S0, method="DOP853", rtol=1e-11, atol=1e-11, t_eval=t_eval)
    assert sol.success, sol.message
    return sol.y.T


def test_nominal_curvature_matches_the_simulator():
    assert K_NOMINAL == dynamics.K_NOMINAL
    s = np.random.default_rng(0).uniform(-1.5, 1.5, size=(20, 3))
    np.testing.assert_allclose(z_coordinates(s), dynamics.to_z(s), rtol=0, atol=1e-15)


def test_regulation_follows_the_designed_linear_loop_exactly():
    ctrl = FeedbackLinearization()
    T = np.linspace(0.0, 60.0, 601)
    s = simulate_true_state_loop(ctrl, 60.0, T)
    z = dynamics.to_z(s, dynamics.K_NOMINAL)
    lin = control.initial_response(ctrl.closed_loop_system(), T, X0=z[0])
    np.testing.assert_allclose(z, lin.outputs.T, rtol=0, atol=1e-6)
    # the comparison only means something if the loop stayed in its linear region
    out = ctrl.compute(s, T)
    assert not out.saturated.any() and not out.guarded.any()
    assert np.max(np.abs(out.u)) < 0.1 * ctrl.u_max
    assert np.max(np.abs(z[:, 2])) / K_NOMINAL < 0.3  # MODEL.md §4, O12: the default triple pole keeps |z3|/k < 0.3


def test_tracking_with_feed_forward_follows_the_designed_linear_loop():
    ref = SinusoidReference(amplitude=0.5, period=80.0, offset=0.2)
    ctrl = FeedbackLinearization(reference=ref)
    T = np.linspace(0.0, 60.0, 6001)  # forced_response interpolates the input linearly: a fine grid
    s = simulate_true_state_loop(ctrl, 60.0, T)
    z = dynamics.to_z(s, dynamics.K_NOMINAL)
    lin = control.forced_response(ctrl.closed_loop_system(), T, ref(T).T, X0=z[0])
    np.testing.assert_allclose(z, lin.outputs.T, rtol=0, atol=1e-6)
    assert not ctrl.compute(s, T).saturated.any()
    # and the error e = z - [r, r', r''] decays with the designed poles: tracking, not just following
    e_end = z[-1] - ref(T[-1])[:3]
    assert abs(e_end[0]) < 0.1 * abs(z[0, 0] - ref(0.0)[0])


def test_distinct_poles_loop_also_exact():
    ctrl = FeedbackLinearization(poles=(-0.08, -0.1, -0.12))
    assert ctrl.design_method == "place"
    T = np.linspace(0.0, 40.0, 401)
    s = simulate_true_state_loop(ctrl, 40.0, T)
    z = dynamics.to_z(s)
    lin = control.initial_response(ctrl.closed_loop_system(), T, X0=z[0])
    np.testing.assert_allclose(z, lin.outputs.T, rtol=0, atol=1e-6)


def _z_rates(s, kappa, u, h=1e-6):
    """dz/dt by central differences of to_z along the vector field of eq. 9 (independent of the derivation)."""
    f = np.stack(dynamics.reduced_rates(tuple(s.T), kappa, u), axis=-1)
    return (dynamics.to_z(s + h * f, kappa) - dynamics.to_z(s - h * f, kappa)) / (2.0 * h)


def _random_states(n, seed, max_angle_deg=80.0):
    rng = np.random.default_rng(seed)
    lim = np.deg2rad(max_angle_deg)
    return np.column_stack([rng.uniform(-10, 10, n), rng.uniform(-lim, lim, n), rng.uniform(-lim, lim, n)])


def test_derivation_dz3_is_affine_in_u_with_corrected_a_and_b():
    k = K_NOMINAL
    s = _random_states(200, 1)
    u = np.random.default_rng(2).uniform(-0.5, 0.5, 200)
    dz = _z_rates(s, k, u)
    z = dynamics.to_z(s, k)
    np.testing.assert_allclose(dz[:, 0], z[:, 1], rtol=1e-8, atol=1e-9)  # z1' = z2
    np.testing.assert_allclose(dz[:, 1], z[:, 2], rtol=1e-6, atol=1e-9)  # z2' = z3 (roundoff eps/h)
    a = -k**2 * np.sin(s[:, 1])
    b = k * np.cos(s[:, 1]) * np.cos(s[:, 2])
    np.testing.assert_allclose(dz[:, 2], a + b * u, rtol=1e-6, atol=1e-12)


def test_corrected_law_linearises_and_the_printed_one_does_not():
    k = K_NOMINAL
    s = _random_states(200, 3, max_angle_deg=60.0)
    s[:, 0] = np.random.default_rng(4).uniform(-3, 3, 200)
    ctrl = FeedbackLinearization(u_max=1e6)  # no saturation: check the bare law
    out = ctrl.compute(s, 0.0)
    assert not out.guarded.any() and not out.saturated.any()
    np.testing.assert_allclose(_z_rates(s, k, out.u)[:, 2], out.v, rtol=1e-6, atol=1e-12)  # dz3/dt = v

    # eq. 13 as printed: (-k^2 sin(beta) + v) / (k cos(beta) sin(gamma))
    u_print = (-(k**2) * np.sin(s[:, 1]) + out.v) / (k * np.cos(s[:, 1]) * np.sin(s[:, 2]))
    dz3_print = _z_rates(s, k, u_print)[:, 2]
    wrong = ~np.isclose(dz3_print, out.v, rtol=1e-3, atol=1e-12)
    assert wrong.mean() > 0.95


def test_controller_uses_nominal_curvature_and_tolerates_a_curvature_error():
    # env-like loop: zero-order hold, dt = 0.1 s, plant curvature off by -10 %, 0, +10 %
    kappa = dynamics.K_NOMINAL * np.array([0.9, 1.0, 1.1])
    ctrl = FeedbackLinearization()
    s = np.tile(S0, (3, 1))
    dt = 0.1
    for i in range(1500):
        s = dynamics.step_reduced(s, kappa, ctrl(s, i * dt), dt, substeps=2)
    assert np.all(np.abs(s[:, 0]) < 0.05)


def test_batch_evaluation_equals_row_by_row():
    ctrl = FeedbackLinearization(reference=SinusoidReference())
    s = _random_states(7, 5)
    t = np.linspace(0.0, 30.0, 7)
    u = ctrl(s, t)
    assert u.shape == (7,) and u.dtype == np.float64
    np.testing.assert_array_equal(u, [ctrl(s[i : i + 1], t[i])[0] for i in range(7)])
    assert ctrl(np.empty((0, 3)), 0.0).shape == (0,)


# -- the linear design -----------------------------------------------------------------------------------
def test_default_gain_is_acker_triple_pole():
    ctrl = FeedbackLinearization()
    assert ctrl.design_method == "acker"
    assert ctrl.u_max == 0.5
    np.testing.assert_allclose(ctrl.K, [[0.001, 0.03, 0.3]], rtol=1e-12)
    np.testing.assert_allclose(np.poly(ctrl.A - ctrl.B @ ctrl.K), np.poly(DEFAULT_POLES), rtol=1e-12)
    np.testing.assert_allclose(ctrl.K, np.atleast_2d(control.acker(A, B, DEFAULT_POLES)), rtol=1e-12)


@pytest.mark.parametrize(
    "poles, method",
    [
        ((-0.1, -0.2, -0.3), "place"),
        ((-0.2, -0.1 + 0.05j, -0.1 - 0.05j), "place"),
        ((-0.1, -0.1, -0.3), "acker"),
        ((-0.5, -0.5, -0.5), "acker"),
    ],
)
def test_pole_placement_gives_the_requested_eigenvalues(poles, method):
    ctrl = FeedbackLinearization(poles=poles)
    assert ctrl.design_method == method
    assert ctrl.K.shape == (1, 3) and np.isrealobj(ctrl.K)
    # compare characteristic polynomials (eigenvalues of a repeated pole are ill-conditioned)
    np.testing.assert_allclose(np.poly(A - B @ ctrl.K), np.real(np.poly(poles)), rtol=1e-9, atol=1e-14)
    sys = ctrl.closed_loop_system()
    np.testing.assert_allclose(sys.A, A - B @ ctrl.K)
    np.testing.assert_allclose(np.poly(sys.A), np.real(np.poly(poles)), rtol=1e-9, atol=1e-14)
    if method == "place":
        np.testing.assert_allclose(np.sort_complex(ctrl.closed_loop_poles), np.sort_complex(poles), atol=1e-9)


def test_lqr_weights_give_control_lqr_gain_and_a_stable_loop():
    Q = np.diag([1.0, 10.0, 100.0])
    ctrl = FeedbackLinearization(Q=Q, R=1e4)
    K_ref, _, _ = control.lqr(A, B, Q, 1e4)
    assert ctrl.design_method == "lqr"
    np.testing.assert_allclose(ctrl.K, K_ref, rtol=1e-12)
    assert np.all(ctrl.closed_loop_poles.real < 0)
    K_default_r, _ = outer_loop_gain(Q=Q)  # R defaults to 1
    np.testing.assert_allclose(K_default_r, control.lqr(A, B, Q, 1.0)[0], rtol=1e-12)


def test_linear_model_is_eq14():
    sys = linear_model()
    np.testing.assert_array_equal(sys.A, A)
    np.testing.assert_array_equal(sys.B, B)
    np.testing.assert_array_equal(sys.C, [[1.0, 0.0, 0.0]])


def test_guard_near_singularity_is_bounded_and_reported():
    ctrl = FeedbackLinearization()
    s = np.array([[0.0, 0.0, np.pi / 2], [1.0, np.pi / 2, 0.0], [-2.0, -np.pi / 2, -np.pi / 2], [0.0, 0.1, 0.2]])
    out = ctrl.compute(s, 0.0)
    np.testing.assert_array_equal(out.guarded, [True, True, True, False])
    assert np.all(np.isfinite(out.u)) and np.all(np.abs(out.u) <= ctrl.u_max)


# -- bad inputs ------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"curvature": 0.0}, "curvature"),
        ({"curvature": -1 / 122}, "curvature"),
        ({"curvature": np.nan}, "curvature"),
        ({"curvature": "k"}, "curvature"),
        ({"u_max": 0.0}, "u_max"),
        ({"u_max": -0.5}, "u_max"),
        ({"u_max": np.inf}, "u_max"),
        ({"denominator_floor": 0.0}, "denominator_floor"),
        ({"denominator_floor": 1.0}, "denominator_floor"),
        ({"poles": (0.1, -0.1, -0.1)}, "negative real part"),
        ({"poles": (0.0, -0.1, -0.1)}, "negative real part"),
        ({"poles": (-0.1, -0.1)}, "3 closed-loop poles"),
        ({"poles": [[-0.1, -0.2, -0.3]]}, "3 closed-loop poles"),
        ({"poles": (-0.1 + 0.1j, -0.1, -0.2)}, "conjugate pairs"),
        ({"poles": (-0.1, -0.2, np.nan)}, "finite"),
        ({"poles": ("a", "b", "c")}, "poles"),
        ({"poles": (-0.1, -0.2, -0.3), "Q": np.eye(3)}, "either poles or"),
        ({"R": 1.0}, "without Q"),
        ({"Q": np.eye(2)}, r"Q must be a \(3, 3\)"),
        ({"Q": [[1, 1, 0], [0, 1, 0], [0, 0, 1]]}, "symmetric"),
        ({"Q": -np.eye(3)}, "positive semidefinite"),
        ({"Q": np.eye(3), "R": 0.0}, "R must be"),
        ({"Q": np.eye(3), "R": np.eye(2)}, "R must be a scalar"),
        ({"Q": np.diag([0.0, 0.0, 1.0])}, "not asymptotically stable"),
        ({"reference": 3.0}, "reference"),
    ],
)
def test_bad_constructor_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FeedbackLinearization(**kwargs)


def test_bad_call_arguments():
    ctrl = FeedbackLinearization()
    with pytest.raises(ValueError, match=r"states must have shape \(B, 3\).*states\[None\]"):
        ctrl(S0, 0.0)
    with pytest.raises(ValueError, match=r"states must have shape \(B, 3\)"):
        ctrl(np.zeros((2, 4)), 0.0)
    with pytest.raises(ValueError, match=r"states must be finite, got states\[1, 2\]"):
        ctrl(np.array([S0, [0.0, 0.0, np.nan]]), 0.0)
    with pytest.raises(ValueError, match="states must be finite"):
        ctrl(np.array([[np.inf, 0.0, 0.0]]), 0.0)
    with pytest.raises(ValueError, match="states must be a real array"):
        ctrl(np.zeros((1, 3), dtype=complex), 0.0)
    with pytest.raises(ValueError, match="t must be finite"):
        ctrl(S0[None], np.nan)
    with pytest.raises(ValueError, match=r"t must be a scalar or have shape \(2,\)"):
        ctrl(np.tile(S0, (2, 1)), np.zeros(3))


def test_bad_reference_outputs():
    with pytest.raises(ValueError, match="reference"):
        FeedbackLinearization(reference=lambda t: np.zeros((len(t), 3)))(S0[None], 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        FeedbackLinearization(reference=lambda t: np.full(4, np.nan))(S0[None], 0.0)
    # a time-invariant (4,) reference is fine
    u = FeedbackLinearization(reference=lambda t: np.array([1.0, 0, 0, 0]))(np.tile(S0, (2, 1)), 0.0)
    assert u.shape == (2,)
