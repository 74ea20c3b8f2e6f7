"""The kinematics (eq. 6, eq. 9), the RK4 integrator and the feedback-linearising coordinates (eq. 10-11)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from needle_gym.plant.backend import NUMPY, SCALAR
from needle_gym.plant.kinematics import (
    K_NOMINAL,
    REDUCED_INDEX,
    from_z,
    full_rates,
    reduced_rates,
    rk4,
    rk4_full_float,
    step_full,
    step_reduced,
    to_z,
)

S0 = np.array([-3.0, np.radians(4.0), np.radians(15.0)])
Q0 = np.array([-3.0, 0.0, 0.0, 0.0, np.radians(4.0), np.radians(15.0)])


def _piecewise_inputs(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.5, 0.5, n), K_NOMINAL * (1 + rng.uniform(-0.05, 0.05, n))


def _reference_path(q0, us, ks, dt):
    """solve_ivp at tight tolerance, one call per control period (zero-order hold)."""
    q = np.array(q0, dtype=float)
    out = [q]
    for u, k in zip(us, ks):
        sol = solve_ivp(lambda t, s, k=k, u=u: np.array(full_rates(s, k, u)), (0, dt), q, method="DOP853",
                        rtol=1e-13, atol=1e-13)
        q = sol.y[:, -1]
        out.append(q)
    return np.array(out)


@pytest.mark.parametrize("substeps, tol", [(1, 1e-9), (4, 1e-11)])
def test_rk4_matches_solve_ivp(substeps, tol):
    us, ks = _piecewise_inputs(200)
    ref = _reference_path(Q0, us, ks, 0.05)
    q = Q0.copy()
    for i, (u, k) in enumerate(zip(us, ks)):
        q = step_full(q, k, u, 0.05, substeps)
        np.testing.assert_allclose(q, ref[i + 1], rtol=0, atol=tol)


def test_rk4_is_fourth_order():
    """Halving the step divides the global error by about 16."""
    us, ks = _piecewise_inputs(20, seed=3)
    us = us * 8  # fast rotation makes the truncation error visible
    ref = _reference_path(Q0, us, ks, 0.5)[-1]
    errs = []
    for sub in (1, 2, 4):
        q = Q0.copy()
        for u, k in zip(us, ks):
            q = step_full(q, k, u, 0.5, sub)
        errs.append(np.max(np.abs(q - ref)))
    assert 12 < errs[0] / errs[1] < 20 and 12 < errs[1] / errs[2] < 20


def test_reduced_model_follows_full_model_exactly():
    us, ks = _piecewise_inputs(500, seed=1)
    q, s = Q0.copy(), S0.copy()
    for u, k in zip(us, ks):
        q, s = step_full(q, k, u, 0.05, 2), step_reduced(s, k, u, 0.05, 2)
        np.testing.assert_array_equal(q[list(REDUCED_INDEX)], s)


def test_scalar_and_numpy_backends_agree():
    us, ks = _piecewise_inputs(300, seed=2)
    qs, qa = tuple(Q0.tolist()), tuple(np.array([v]) for v in Q0)
    for u, k in zip(us, ks):
        qs = rk4(full_rates, qs, 0.05, 1, float(k), float(u), 1.0, SCALAR)
        qa = rk4(full_rates, qa, 0.05, 1, k, u, 1.0, NUMPY)
    np.testing.assert_allclose(np.array(qs), np.concatenate(qa), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("substeps", [1, 3])
def test_written_out_float_rk4_equals_the_generic_form_bit_for_bit(substeps):
    us, ks = _piecewise_inputs(300, seed=3)
    qg = qf = tuple(Q0.tolist())
    for u, k in zip(us, ks):
        qg = rk4(full_rates, qg, 0.05, substeps, float(k), float(u), 0.8, SCALAR)
        qf = rk4_full_float(qf, 0.05, substeps, float(k), float(u), 0.8)
        assert qf == qg


@pytest.mark.parametrize("substeps", [1, 2])
def test_written_out_float_rk4_keeps_signed_zeros_bit_for_bit(substeps):
    """States, inputs and curvatures with +0.0 / -0.0 components (a reset state has y = z = alpha = -0.0 when
    x0 < 0): the float kernel returns the generic form's numbers including the sign of every zero."""
    rng = np.random.default_rng(6)
    for _ in range(400):
        q = tuple(float(rng.choice([0.0, -0.0])) if rng.random() < 0.4 else float(rng.uniform(-1.4, 1.4))
                  for _ in range(6))
        u = float(rng.choice([0.0, -0.0, rng.uniform(-1, 1)]))
        for k in (K_NOMINAL, 0.0, -0.0):
            qg = rk4(full_rates, q, 0.05, substeps, k, u, 1.0, SCALAR)
            qf = rk4_full_float(q, 0.05, substeps, k, u)
            assert np.array(qf).tobytes() == np.array(qg).tobytes(), (q, u, k)


@pytest.mark.parametrize("xp", [SCALAR, NUMPY])
def test_rk4_forms_stage_points_only_in_the_components_the_rates_read(xp):
    """``full_rates.reads``: rk4 skips the stage points of x, y, z (unread); a rates function without ``reads``
    (every stage component formed) gives the same numbers bit for bit."""
    assert full_rates.reads == (3, 4, 5) and reduced_rates.reads == (1, 2)
    rng = np.random.default_rng(7)
    for rates, n in ((full_rates, 6), (reduced_rates, 3)):
        def plain(q, *a, rates=rates):
            assert not hasattr(plain, "reads")
            return rates(q, *a)

        for _ in range(50):
            if xp is SCALAR:
                q, k, u = tuple(rng.normal(0, 0.5, n).tolist()), float(rng.uniform(0, 0.02)), float(rng.normal())
            else:
                q, k, u = tuple(rng.normal(0, 0.5, (n, 9))), rng.uniform(0, 0.02, 9), rng.normal(size=9)
            a = rk4(rates, q, 0.05, 2, k, u, 0.9, xp)
            b = rk4(plain, q, 0.05, 2, k, u, 0.9, xp)
            assert np.array(a).tobytes() == np.array(b).tobytes()


def test_batched_step_equals_one_by_one():
    rng = np.random.default_rng(4)
    q = Q0 + rng.normal(0, 0.1, (7, 6))
    u, k = rng.uniform(-1, 1, 7), K_NOMINAL * (1 + rng.uniform(-0.1, 0.1, 7))
    batch = step_full(q, k, u, 0.05, 3)
    for i in range(7):
        np.testing.assert_array_equal(batch[i], step_full(q[i], k[i], u[i], 0.05, 3))


def test_z_coordinates_round_trip_and_derivatives():
    """z = [x, sin b, k cos b sin g] (eq. 10 corrected); with k' = k + dk (eq. 11 corrected):
    dz2/dt = (1 + da1) z3, dz3/dt = -k^2 z2 - da2 z2 + k cos b cos g u, da1 = dk/k, da2 = k dk."""
    rng = np.random.default_rng(5)
    s = np.column_stack([rng.uniform(-5, 5, 50), rng.uniform(-1.2, 1.2, 50), rng.uniform(-1.2, 1.2, 50)])
    np.testing.assert_allclose(from_z(to_z(s)), s, atol=1e-12)
    k = K_NOMINAL
    dk = 0.05 * k * rng.uniform(-1, 1, 50)
    u = rng.uniform(-1, 1, 50)
    h = 1e-6
    sp = s + h * np.stack(reduced_rates(s.T, k + dk, u), axis=-1)
    sm = s - h * np.stack(reduced_rates(s.T, k + dk, u), axis=-1)
    dz = (to_z(sp) - to_z(sm)) / (2 * h)  # chain rule along the flow, to O(h^2)
    z = to_z(s)
    b, g = s[:, 1], s[:, 2]
    np.testing.assert_allclose(dz[:, 0], z[:, 1], atol=1e-8)
    np.testing.assert_allclose(dz[:, 1], (1 + dk / k) * z[:, 2], atol=1e-10)
    expect3 = -k * k * z[:, 1] - k * dk * z[:, 1] + k * np.cos(b) * np.cos(g) * u
    np.testing.assert_allclose(dz[:, 2], expect3, atol=1e-10)


@pytest.mark.parametrize("kw", [{"dt": 0.0}, {"dt": -0.05}, {"dt": np.nan}, {"substeps": 0}, {"substeps": 1.5}])
def test_step_rejects_bad_arguments(kw):
    args = {"dt": 0.05, "substeps": 1, **kw}
    name = next(iter(kw))
    with pytest.raises(ValueError, match=name):
        step_full(Q0, K_NOMINAL, 0.0, args["dt"], args["substeps"])


def test_from_z_rejects_unreachable_z3():
    with pytest.raises(ValueError, match="z3"):
        from_z(np.array([0.0, 0.0, 2 * K_NOMINAL]))
