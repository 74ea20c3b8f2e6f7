"""The compiled kernel (``compiled=``, needle_gym.filters.compiled) against the generic NumPy filter, its reference:
every preset, with and without the curvature state, the options a user may override, over 1,000 steps of simulated
needle data with dropouts (NaN) and outliers; the fallbacks to the generic code, chosen at construction and per step."""

import numpy as np
import pytest

from needle_gym.estimation.compiled_model import needle_compiled_model
from needle_gym.estimation.model import default_filter_setup, needle_models
from needle_gym.filters import CholeskyError, make_filter
from needle_gym.plant.kinematics import K_NOMINAL

PRESETS = ["ukf", "svd-ukf", "aukf", "asvd-ukf", "robust-ukf"]
TOL = 1e-12
CM = needle_compiled_model()


def setup(aug=False):
    fx, hx = needle_models(estimate_curvature=aug)
    d = default_filter_setup(estimate_curvature=aug)
    x0 = np.array([-3.0, np.deg2rad(4.0), np.deg2rad(15.0)] + ([np.log(K_NOMINAL)] if aug else []))
    return fx, hx, x0, d["P0"], d["Q"], d["R"]


def data(T, B, seed, aug=False, outliers=True):
    """Inputs and frames of ``B`` needles driven by the model itself (curvature 1.2x the nominal with the curvature
    state), the true start off the prior by about its sd; 5 % of the frames dropped (NaN), 3 % outliers (+2 mm).
    Without outliers for the adaptive factor: its inflation on each outlier drives the filter itself to an
    ill-conditioned P (eigenvalues 1e6: there the generic code's own two eigensolvers, LAPACK and Jacobi, differ by
    1e-4), the paper's filter being unsafe with outliers (README's findings)."""
    rng = np.random.default_rng(seed)
    fx, _ = needle_models(kappa=K_NOMINAL * (1.2 if aug else 1.0))
    s = np.array([-3.0, np.deg2rad(4.0), np.deg2rad(15.0)]) + rng.normal(size=(B, 3)) * [0.1, 0.02, 0.05]
    us = 0.3 * np.sin(0.01 * np.arange(T))[:, None] + 0.1 * rng.normal(size=(T, B))
    ys = np.empty((T, B))
    for t in range(T):
        s = fx(s[:, None, :], us[t][:, None, None])[:, 0]
        ys[t] = s[:, 0] + 0.14 * rng.normal(size=B)
    ys[rng.random((T, B)) < (0.03 if outliers else 0.0)] += 2.0
    ys[rng.random((T, B)) < 0.05] = np.nan
    return us, ys


def close(a, b, what, t):
    """The largest difference of ``a`` from ``b``, relative to ``max(1, |b|)`` (NaN where ``b`` is NaN)."""
    a, b = np.asarray(a, dtype=float), np.broadcast_to(np.asarray(b, dtype=float), np.shape(a))
    assert (np.isnan(a) == np.isnan(b)).all(), f"{what} NaN pattern differs at step {t}"
    ok = ~np.isnan(a)
    return float((np.abs(a[ok] - b[ok]) / np.maximum(1.0, np.abs(b[ok]))).max()) if ok.any() else 0.0


def same_filters(a, b, t) -> dict:
    """The compiled filter ``a`` against the generic ``b`` after step ``t`` (estimate, prior, noise state,
    diagnostics): the largest differences by name; the NaN patterns and the options' Nones must be the same."""
    err = {name: close(getattr(a, name), getattr(b, name), name, t)
           for name in ("x", "P", "x_prior", "P_prior", "R", "diverged")}
    da, db = a.diagnostics, b.diagnostics
    for name in ("K", "y", "S", "nis", "log_likelihood", "adaptive_factor", "residual_statistic", "gated", "weight"):
        va, vb = getattr(da, name), getattr(db, name)
        assert (va is None) == (vb is None), name
        if va is not None:  # (nis and the log-likelihood square the innovation: twice its relative error)
            err[name] = close(va, vb, name, t) / (10.0 if name in ("nis", "log_likelihood") else 1.0)
    if b.sage_husa is not None:
        err["b^k"] = close(a.sage_husa.b_pow, b.sage_husa.b_pow, "b^k", t)
    if b.robust is not None and b.robust.vb:
        err["VB"] = max(close(a.robust.alpha, b.robust.alpha, "VB", t), close(a.robust.beta, b.robust.beta, "VB", t))
    return err


def worst(errs: list[dict]) -> tuple[float, str, int]:
    """``(error, name, step)`` of the largest of the steps' differences."""
    return max((e, name, t) for t, d in enumerate(errs) for name, e in d.items())


def run_pair(name, B, T, aug, seed=0, floats=False, **opts):
    """``T`` steps of the compiled filter and the generic one: every step's differences within 1e-12 (relative to
    ``max(1, |value|)``; nis and the log-likelihood within 1e-11). With the adaptive factor the bound is the larger of
    1e-12 and twice what the generic code's own two eigen/Cholesky paths (LAPACK and the vectorised kernels) differ
    by on the same data: its inflation makes ``P`` ill-conditioned, so rounding grows over the steps in both
    (e.g. 7.5e-12 in ``P`` over 1,000 steps of the curvature state at B = 5, the kernel 8.4e-12)."""
    fx, hx, x0, P0, Q, R = setup(aug)
    x0 = np.tile(x0, (B, 1))
    a = make_filter(name, fx, hx, x0, P0, Q, R, compiled=CM, **opts)
    b = make_filter(name, fx, hx, x0, P0, Q, R, **opts)
    assert a.compiled_kernel is not None and b.compiled_kernel is None
    adaptive = a.config.adaptive is not None
    c = make_filter(name, fx, hx, x0, P0, Q, R, kernel="vectorized", **opts) if adaptive else None
    us, ys = data(T, B, seed, aug, outliers=not adaptive)
    errs, floor = [], 0.0
    for t in range(T):
        y, u = (float(ys[t, 0]), float(us[t, 0])) if floats else (ys[t], us[t])
        a.step(y, u)
        b.step(y, u)
        errs.append(same_filters(a, b, t))
        if c is not None:
            c.step(y, u)
            floor = max(floor, worst([same_filters(c, b, t)])[0])
    err, what, t = worst(errs)
    assert err <= max(TOL, 2.0 * floor), f"{what} differs by {err:.3g} at step {t} (the generic code's: {floor:.3g})"
    return a, b


@pytest.mark.parametrize("aug", [False, True], ids=["n=3", "n=4"])
@pytest.mark.parametrize("name", PRESETS)
def test_one_filter_equals_the_generic_filter_over_1000_steps(name, aug):
    """B = 1 as an env steps it (Python floats): the kernel's one call per step == the generic code."""
    a, _ = run_pair(name, 1, 1000, aug, seed=1, floats=True)
    if name == "robust-ukf":
        assert a.diagnostics.gated is not None


@pytest.mark.parametrize("aug", [False, True], ids=["n=3", "n=4"])
@pytest.mark.parametrize("name", PRESETS)
def test_a_batch_equals_the_generic_filter(name, aug):
    """B = 5 (serial rows) over 1,000 steps; the generic code's small-batch path is the reference."""
    run_pair(name, 5, 1000, aug, seed=2)


@pytest.mark.parametrize("name", ["ukf", "asvd-ukf", "robust-ukf"])
def test_a_large_batch_on_threads_equals_the_generic_filter(name, monkeypatch):
    """B = 300 (numba's threads; the generic code's batch-last layout and Jacobi kernel) over 60 steps, the kernel
    allowed past its default largest batch."""
    from needle_gym.filters import kernel

    monkeypatch.setattr(kernel, "COMPILED_MAX_ROWS", 10**9)
    run_pair(name, 300, 60, name == "robust-ukf", seed=3)


def test_a_batch_past_the_kernels_largest_runs_the_generic_code():
    from needle_gym.filters import kernel

    fx, hx, x0, P0, Q, R = setup()
    B = kernel.COMPILED_MAX_ROWS
    assert make_filter("ukf", fx, hx, np.tile(x0, (B, 1)), P0, Q, R, compiled=CM).compiled_kernel is not None
    assert make_filter("ukf", fx, hx, np.tile(x0, (B + 1, 1)), P0, Q, R, compiled=CM).compiled_kernel is None


OPTIONS = [
    {"sqrt": "cholesky", "adaptive": "two-segment", "c": 1.5, "factor_min": 0.1},
    {"adaptive": "three-segment", "c1": 5.0, "inflation": "paper"},
    {"noise": "sage-husa", "guard": "fallback", "b": 0.95},
    {"noise": "sage-husa", "R_min": 0.01, "R_max": 0.03},
    {"gate": 0.99, "weighting": "student-t", "dof": 3.0},
    {"noise": "vb", "vb_forgetting": 0.95, "vb_iterations": 4, "vb_strength": 5.0},
    {"weighting": "huber", "huber_k": 1.5, "noise": "sage-husa"},
    {"alpha": 0.8, "beta": 2.0, "kappa": 1.0},
    {"spread": "literal", "rho": 1.1},
    {"on_failure": "mark"},
]


@pytest.mark.parametrize("opts", OPTIONS, ids=lambda o: ",".join(o))
def test_options_a_user_may_override_equal_the_generic_filter(opts):
    run_pair("asvd-ukf" if "sqrt" in opts or "adaptive" in opts else "svd-ukf", 2, 300, False, seed=4, **opts)
    run_pair("robust-ukf", 1, 300, True, seed=5, floats=True, **{k: v for k, v in opts.items()
                                                                    if k not in ("R_min", "R_max", "guard", "b")
                                                                    or "noise" not in opts})


@pytest.mark.parametrize("opts", [{"timing": "yang"}, {"noise": "sage-husa", "estimate_mean": True},
                                  {"kernel": "lapack"}, {"kernel": "vectorized"}, {"alpha": 0.1}])
def test_options_outside_the_kernel_run_the_generic_code(opts):
    fx, hx, x0, P0, Q, R = setup()
    name = "asvd-ukf" if "timing" in opts else "ukf"
    a = make_filter(name, fx, hx, x0, P0, Q, R, compiled=CM, **opts)
    b = make_filter(name, CM.fx_batch, hx, x0, P0, Q, R, **opts)  # the generic code on the compiled model's fx
    assert a.compiled_kernel is None
    us, ys = data(50, 1, 6)
    for t in range(50):
        a.step(ys[t], us[t])
        b.step(ys[t], us[t])
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.P, b.P)


def test_two_measurements_run_the_generic_code():
    fx, _, x0, P0, Q, _ = setup()
    a = make_filter("ukf", fx, lambda X: X[..., :2], x0, P0, Q, np.eye(2) * 0.02, compiled=CM)
    assert a.compiled_kernel is None


def test_a_step_the_kernel_cannot_take_falls_back_and_raises_or_marks_as_the_generic_code():
    """A covariance that is not positive definite (Cholesky): the generic code raises CholeskyError, or marks the
    row diverged and freezes it; the kernel then takes the next steps with the frozen row."""
    fx, hx, x0, P0, Q, R = setup()
    x0 = np.tile(x0, (3, 1))
    for mark in (False, True):
        opts = {"on_failure": "mark"} if mark else {}
        a = make_filter("ukf", fx, hx, x0, P0, Q, R, compiled=CM, **opts)
        b = make_filter("ukf", fx, hx, x0, P0, Q, R, **opts)
        us, ys = data(40, 3, 7)
        for f in (a, b):
            f.step(ys[0], us[0])
            f.reset_rows(1, x0[1], np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))  # singular
        if not mark:
            with pytest.raises(CholeskyError):
                a.step(ys[1], us[1])
            continue
        for t in range(1, 40):
            a.step(ys[t], us[t])
            b.step(ys[t], us[t])
            assert worst([same_filters(a, b, t)])[0] <= TOL
        assert a.diverged.tolist() == [False, True, False]


def _kernel_and_generic(name="asvd-ukf"):
    """The same one-row filter with the compiled kernel and without it."""
    fx, hx, x0, P0, Q, R = setup()
    return make_filter(name, fx, hx, x0, P0, Q, R, compiled=CM), make_filter(name, fx, hx, x0, P0, Q, R)


def test_predict_and_update_alone_equal_step_and_a_replaced_prior_runs_the_generic_update():
    a, b = _kernel_and_generic()
    us, ys = data(100, 1, 8)
    for t in range(100):
        for f in (a, b):
            f.predict(us[t])
            if t == 50:  # the prior replaced between predict and update
                f.x_prior = f.x = f.x_prior + 0.01
            f.update(ys[t])
        assert worst([same_filters(a, b, t)])[0] <= TOL
    # the same points (the eigenvectors' order and signs are the solver's: the set is what counts)
    pa, pb = (np.array(sorted(f.sigmas_f[0].tolist())) for f in (a, b))
    np.testing.assert_allclose(pa, pb, rtol=0, atol=TOL)


def test_an_update_after_a_step_uses_the_steps_prior_made_when_read():
    """After a whole step the prior is made arrays only when read (the kernel's lazy prior): a second update from
    it, a prior read then updated, and a prior replaced after the step all give the generic code's numbers."""
    a, b = _kernel_and_generic()
    us, ys = data(90, 1, 10)
    for t in range(90):
        for f in (a, b):
            f.step(ys[t], us[t])
            if t % 3 == 0:
                f.update(ys[t] + 0.05)  # from the step's prior, not yet read
            elif t % 3 == 1:
                _ = f.P_prior  # read, then updated from
                f.update(ys[t] - 0.05)
            elif t == 44:
                f.x_prior = f.x_prior + 0.01  # replaced: the generic update
                f.update(ys[t])
        assert worst([same_filters(a, b, t)])[0] <= TOL
    assert a.compiled_kernel.buf is not None


def test_reset_rows_and_a_replaced_noise_state_are_read_back():
    fx, hx, x0, P0, Q, R = setup()
    x0 = np.tile(x0, (4, 1))
    a = make_filter("aukf", fx, hx, x0, P0, Q, R, compiled=CM)
    b = make_filter("aukf", fx, hx, x0, P0, Q, R)
    us, ys = data(60, 4, 9)
    for t in range(60):
        for f in (a, b):
            f.step(ys[t], us[t])
            if t == 20:
                f.reset_rows([0, 2], x0[0], P0)
            if t == 40:
                f.Q = f.Q * 2.0
        assert worst([same_filters(a, b, t)])[0] <= TOL


@pytest.mark.parametrize("aug", [False, True], ids=["n=3", "n=4"])
@pytest.mark.parametrize("wide", [False, True], ids=["within", "beyond"])
def test_the_compiled_model_equals_the_numpy_model(aug, wide):
    """numba's second form of the model (compiled_model.fx_points, the kernel's, here through the batch form
    fx_batch) == needle_models' fx (its NumPy tangent form) to an ulp of tan: within the range where the half
    angles' tangent is Cephes' form (|beta|, |gamma| < 1.3, half angles under pi/4) and beyond it, where the points
    are taken again with the library's tan; hx is the tip's x."""
    from needle_gym.estimation import compiled_model

    fx, _ = needle_models(dt=0.05, kappa=1 / 90, substeps=2, estimate_curvature=aug)
    theta = needle_compiled_model(dt=0.05, kappa=1 / 90, substeps=2).theta
    rng = np.random.default_rng(10)
    n = 4 if aug else 3
    X = rng.uniform(-2.8, 2.8, size=(64, n)) if wide else rng.uniform(-1.3, 1.3, size=(64, n))
    if aug:
        X[:, 3] = rng.uniform(-12.0, 0.0, size=64)
    u = rng.uniform(-0.5, 0.5, size=64)
    want = fx(X, u[:, None])
    got = needle_compiled_model(dt=0.05, kappa=1 / 90, substeps=2).fx_batch(X, u[:, None])
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-14)
    assert all(compiled_model.hx(X[j], theta) == X[j, 0] for j in range(64))


def test_a_filter_on_the_kernel_pickles():
    import pickle

    fx, hx, x0, P0, Q, R = setup()
    a = make_filter("ukf", fx, hx, x0, P0, Q, R, compiled=CM)
    a.step(-3.0, 0.1)
    cm = pickle.loads(pickle.dumps(CM))
    np.testing.assert_array_equal(cm.theta, CM.theta)
    assert cm.steps is CM.steps


def test_allow_rows_raises_the_cap_for_its_block_only_and_never_lowers_it():
    from needle_gym.filters import kernel

    before = kernel.COMPILED_MAX_ROWS
    with kernel.allow_rows(10_000):
        assert kernel.COMPILED_MAX_ROWS == 10_000
    assert kernel.COMPILED_MAX_ROWS == before
    with kernel.allow_rows(1):
        assert kernel.COMPILED_MAX_ROWS == before
    with pytest.raises(RuntimeError), kernel.allow_rows(500):
        raise RuntimeError("inside")
    assert kernel.COMPILED_MAX_ROWS == before
