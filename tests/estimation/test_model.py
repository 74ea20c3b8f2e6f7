"""needle_gym.estimation.model: the batched needle callables for the filters."""

import numpy as np
import pytest

from needle_gym.estimation.model import default_filter_setup, needle_models
from needle_gym.plant.kinematics import K_NOMINAL, step_reduced
from needle_gym.plant.ultrasound import Ultrasound


def reference_fx(x, u, substeps=1):
    """The literal form ``rk4(reduced_rates, ...)`` on arrays, with the filters' input convention ``(..., 1)``."""
    return step_reduced(x, K_NOMINAL, 0.0 if u is None else np.asarray(u)[..., 0], 0.05, substeps)


@pytest.mark.parametrize("substeps", [1, 3])
@pytest.mark.parametrize("shape", [(3,), (1, 7, 3), (5, 3), (2, 8, 3)])
def test_fx_few_points_is_bit_identical_to_rk4_of_reduced_rates(shape, substeps):
    fx, hx = needle_models(dt=0.05, kappa=K_NOMINAL, substeps=substeps)
    rng = np.random.default_rng(0)
    x = rng.normal(size=shape) * [1.0, 0.5, 1.0]
    u = rng.normal(size=shape[:-1] + (1,))
    out = fx(x, u)
    assert out.shape == x.shape and out.dtype == np.float64
    np.testing.assert_array_equal(out, reference_fx(x, u, substeps=substeps))
    np.testing.assert_array_equal(out, step_reduced(x, K_NOMINAL, u[..., 0], 0.05, substeps))
    np.testing.assert_array_equal(fx(x, None), reference_fx(x, None, substeps=substeps))
    np.testing.assert_array_equal(hx(x), x[..., :1])


@pytest.mark.parametrize("substeps", [1, 3])
@pytest.mark.parametrize("shape", [(17, 3), (4, 7, 3), (300, 7, 3)])
def test_fx_many_points_agrees_with_rk4_of_reduced_rates(shape, substeps):
    fx, _ = needle_models(dt=0.05, kappa=K_NOMINAL, substeps=substeps)
    rng = np.random.default_rng(0)
    x = rng.normal(size=shape) * [1.0, 0.3, 3.0]
    x[..., 1] = np.clip(x[..., 1], -1.3, 1.3)
    x[..., 2].flat[:3] = [np.pi, -np.pi, 20.0]  # half-angle tangent at +/- pi/2, a large angle
    u = rng.normal(size=shape[:-1] + (1,)) * 3
    for uu in (u, None):
        out = fx(x, uu)
        assert out.shape == x.shape
        np.testing.assert_allclose(out, reference_fx(x, uu, substeps=substeps), rtol=0, atol=1e-14 * np.abs(x).max())


@pytest.mark.parametrize("substeps", [1, 3])
def test_fx_few_points_keep_signed_zeros_bit_for_bit(substeps):
    """fx on a few points (Python floats, the single filter's generic path) with +0.0 / -0.0 components."""
    fx, hx = needle_models(substeps=substeps)
    rng = np.random.default_rng(4)
    for _ in range(200):
        x = np.where(rng.random((7, 3)) < 0.4, rng.choice([0.0, -0.0], (7, 3)), rng.uniform(-1.4, 1.4, (7, 3)))
        u = float(rng.choice([0.0, -0.0, rng.uniform(-1, 1)]))
        out = fx(x, np.array([[u]]))
        assert out.tobytes() == reference_fx(x, np.full((7, 1), u), substeps).tobytes()
        assert hx(x)[:, 0].tolist() == x[:, 0].tolist()


def test_hx_and_R_come_from_the_sensor():
    _, hx = needle_models()
    assert hx is Ultrasound.hx and hx is needle_models(dt=0.1, substeps=2)[1]
    np.testing.assert_array_equal(default_filter_setup(0.16)["R"], Ultrasound(0.16).R)


def test_fx_broadcasts_u_over_sigma_points():
    fx, _ = needle_models()
    rng = np.random.default_rng(1)
    X = rng.normal(size=(4, 7, 3)) * 0.3
    u = rng.normal(size=(4, 1, 1))
    np.testing.assert_array_equal(fx(X, u), fx(X, np.broadcast_to(u, (4, 7, 1)).copy()))
    X1 = X[:1]
    np.testing.assert_allclose(fx(X1, u[:1]), fx(X, u)[:1], rtol=0, atol=1e-15)  # Python floats ~ NumPy


def test_fx_accepts_batch_last_memory():
    fx, _ = needle_models()
    rng = np.random.default_rng(2)
    Xt = rng.normal(size=(3, 7, 60)) * 0.4  # the filters' layout for large batches: X = Xt.T, (60, 7, 3)
    X = Xt.T
    for u in (rng.normal(size=(60, 1, 1)), rng.normal(size=(7, 1)), None):
        out = fx(X, u)
        np.testing.assert_array_equal(out, fx(np.ascontiguousarray(X), u))  # same numbers in either layout
        np.testing.assert_allclose(out, reference_fx(np.ascontiguousarray(X), u), rtol=0, atol=1e-14)
        if u is not None:
            assert out.T.flags.c_contiguous  # layout kept


def test_bad_arguments():
    with pytest.raises(ValueError, match="dt"):
        needle_models(dt=0.0)
    with pytest.raises(ValueError, match="substeps"):
        needle_models(substeps=0)
    fx, _ = needle_models()
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3\)"):
        fx(np.zeros((2, 4)), None)
    with pytest.raises(ValueError, match="R0"):
        default_filter_setup(R0=-1.0)


def test_default_filter_setup():
    d = default_filter_setup()
    np.testing.assert_allclose(np.diag(d["Q"]), [1e-6, 1e-7, 1e-6])
    np.testing.assert_allclose(d["R"], [[0.02]])
    assert d["P0"][0, 0] == 0.02 and np.all(np.linalg.eigvalsh(d["P0"]) > 0)
    assert default_filter_setup(R0=0.16)["R"][0, 0] == 0.16
