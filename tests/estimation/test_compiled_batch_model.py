"""The compiled model's own tangent and its batch form (needle_gym.estimation.compiled_model): ``tan`` within an
ulp of NumPy's; ``fx_batch`` equal to the NumPy model at every batch shape, the same on one thread as on numba's
threads; the generic filter code given ``compiled=`` runs it where the kernel does not apply."""

import math

import numba
import numpy as np
import pytest

from needle_gym.estimation import compiled_model as cm
from needle_gym.estimation.model import default_filter_setup, needle_models
from needle_gym.filters import kernel, make_filter


@numba.njit
def _tans(x, out):
    for i in range(x.shape[0]):
        out[i] = cm.tan(x[i])


def test_tan_is_within_an_ulp_of_numpys_and_the_librarys_beyond_pi_4():
    rng = np.random.default_rng(0)
    inside = np.concatenate([rng.uniform(-math.pi / 4, math.pi / 4, 200_000), [0.0, -0.0, 1e-300, -1e-12,
                                                                                 math.pi / 4, -math.pi / 4]])
    got = np.empty_like(inside)
    _tans(inside, got)
    want = np.tan(inside)
    assert np.all(np.abs(got - want) <= np.spacing(np.abs(want)))
    assert np.array_equal(np.signbit(got), np.signbit(want))  # -0.0 stays -0.0
    outside = np.concatenate([rng.uniform(0.7854, 40.0, 1000) * rng.choice([-1, 1], 1000), [np.nan, np.inf]])
    got = np.empty_like(outside)
    _tans(outside, got)
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(got, [math.tan(v) if math.isfinite(v) else math.nan for v in outside])


@pytest.mark.parametrize("aug", [False, True], ids=["n=3", "n=4"])
@pytest.mark.parametrize("B", [1, 40, 2000], ids=lambda b: f"B={b}")
def test_the_batch_form_equals_the_numpy_model_on_one_thread_and_on_all(aug, B):
    """``fx_batch`` on ``(B, 2n + 1, n)`` points (inputs per row, or None) against ``needle_models``' fx, with a
    share of the points beyond the half angles' pi/4 (taken again with the library's tan); 2,000 rows are 2n + 1
    times more points than :data:`~needle_gym.estimation.compiled_model.POINTS_PARALLEL`, on numba's threads in
    chunks, and equal bit for bit to the one-thread driver."""
    n = 4 if aug else 3
    fx, _ = needle_models(dt=0.05, kappa=1 / 90, substeps=2, estimate_curvature=aug)
    model = cm.needle_compiled_model(dt=0.05, kappa=1 / 90, substeps=2)
    rng = np.random.default_rng(B)
    X = rng.normal(size=(B, 2 * n + 1, n)) * [1.0, 0.4, 0.6] + [0.0, 0.0, 0.3] if not aug else \
        np.concatenate([rng.normal(size=(B, 9, 3)) * [1.0, 0.4, 0.6], rng.uniform(-6, -3, (B, 9, 1))], axis=2)
    pts = X.reshape(-1, n)
    pts[::97, 1], pts[3::89, 2] = 3.0, -4.0  # half angles 1.5 and -2 (Cephes' form is 1e-10 and 3e-9 off there)
    u = rng.uniform(-0.5, 0.5, size=(B, 1, 1))
    got = model.fx_batch(X, u)
    assert got.shape == X.shape and got.flags.c_contiguous
    np.testing.assert_allclose(got, fx(X, u), rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(model.fx_batch(X, None), model.fx_batch(X, np.zeros((B, 1, 1))))
    one = np.empty((B * (2 * n + 1), n))
    cm.points(X.reshape(-1, n), np.repeat(u.ravel(), 2 * n + 1), model.theta, one)
    np.testing.assert_array_equal(one.reshape(X.shape), got)


def test_the_generic_code_runs_the_batch_form_past_the_kernels_rows():
    """A batch over COMPILED_MAX_ROWS rows given ``compiled=`` has no kernel: its steps are the generic code's with
    the model's ``fx_batch`` (bit for bit a filter given it as its fx), within 1e-12 of the NumPy model's."""
    fx, hx = needle_models()
    d = default_filter_setup()
    B = kernel.COMPILED_MAX_ROWS + 8
    rng = np.random.default_rng(3)
    x0 = np.array([-3.0, 0.07, 0.26]) + rng.normal(size=(B, 3)) * [0.1, 0.01, 0.02]
    model = cm.needle_compiled_model()
    a = make_filter("asvd-ukf", fx, hx, x0, d["P0"], d["Q"], d["R"], compiled=model)
    b = make_filter("asvd-ukf", model.fx_batch, hx, x0, d["P0"], d["Q"], d["R"])
    c = make_filter("asvd-ukf", fx, hx, x0, d["P0"], d["Q"], d["R"])
    assert a.compiled_kernel is None
    for _ in range(200):
        y, u = -3.0 + 0.14 * rng.normal(size=B), 0.1 * rng.normal(size=B)
        for f in (a, b, c):
            f.step(y, u)
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.P, b.P)
    np.testing.assert_allclose(a.x, c.x, rtol=1e-12, atol=1e-12)
