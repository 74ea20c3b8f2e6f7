"""Argument checks (ValueError naming argument/value/rule) and factorisation failures (LinAlgError subclasses)."""

import numpy as np
import pytest

from needle_gym import filters
from needle_gym.estimation.model import default_filter_setup, needle_models
from needle_gym.filters import CholeskyError, NonFiniteError, SigmaPointConfig, make_filter

FX, HX = needle_models()
D = default_filter_setup()
X0 = np.array([-3.0, 0.07, 0.26])


def mk(name="ukf", x0=None, P0=None, Q=None, R=None, **kw):
    return make_filter(name, FX, HX, X0 if x0 is None else x0, D["P0"] if P0 is None else P0,
                       D["Q"] if Q is None else Q, D["R"] if R is None else R, **kw)


def mk_indefinite(name="ukf", x0=None, P0=None, **kw):
    """A filter whose P is ``P0`` though it is not positive definite: set after construction (the constructor
    refuses an indefinite P0), as a covariance that rounding made indefinite would be."""
    f = mk(name, x0=x0, **kw)
    f.P = np.array(np.broadcast_to(P0, f.P.shape))
    return f


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"x0": np.zeros((2, 3, 1))}, r"x0 must have shape \(B, n\)"),
        ({"x0": [np.nan, 0.0, 0.0]}, r"x0 must be finite"),
        ({"P0": np.eye(2)}, r"P0 must have shape \(3, 3\)"),
        ({"P0": np.full((3, 3), np.nan)}, r"P0 must be finite"),
        ({"P0": np.diag([1.0, -1.0, 1.0])}, r"P0 must have a non-negative diagonal"),
        ({"P0": np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]])}, r"P0 must be symmetric"),
        ({"Q": -np.eye(3)}, r"Q must have a non-negative diagonal"),
        ({"Q": np.eye(3)[None].repeat(2, 0)}, r"Q must have shape \(3, 3\) or \(1, 3, 3\)"),
        ({"R": np.array([[0.0]])}, r"R must have a positive diagonal"),
        ({"R": np.array([[-0.02]])}, r"R must have a positive diagonal"),
        ({"R": np.array([[np.inf]])}, r"R must be finite"),
        ({"sqrt": "qr"}, r"sqrt must be one of \('cholesky', 'svd'\), got sqrt='qr'"),
        ({"b": 2.0}, r"b must be a finite number in \(0, 1\)"),
        ({"adaptive": "yes"}, r"adaptive must be one of"),
        ({"guard": "none"}, r"guard must be one of"),
        ({"timing": "late"}, r"timing must be one of"),
        ({"alpha": 0.0}, r"alpha must be a finite number > 0"),
        ({"bogus": 1}, r"unknown option\(s\) \['bogus'\]"),
        ({"adaptive": "three-segment", "c1": 1.0}, r"c1 must exceed c"),
        ({"kernel": "gpu"}, r"method must be one of"),
        ({"estimate_mean": True}, r"\['estimate_mean'\] apply only with noise='sage-husa', got noise=None"),
        ({"noise": "vb", "R_min": 1e-4}, r"\['R_min'\] apply only with noise='sage-husa', got noise='vb'"),
        ({"noise": "sage-husa", "R_min": 5.0, "R_max": 0.1}, r"R_min must not exceed R_max, got R_min=5.0"),
    ],
)
def test_bad_constructor_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        mk(**kwargs)


@pytest.mark.parametrize("name", ["ukf", "svd-ukf", "ekf"])
def test_an_indefinite_measurement_noise_is_refused(name):
    # a positive diagonal is not enough for p > 1: [[1, 2], [2, 1]] has the eigenvalue -1
    hx = lambda x: x[..., :2]  # noqa: E731
    with pytest.raises(ValueError, match="R must be positive definite; got its smallest eigenvalue -1"):
        make_filter(name, FX, hx, X0, D["P0"], D["Q"], np.array([[1.0, 2.0], [2.0, 1.0]]))
    make_filter(name, FX, hx, X0, D["P0"], D["Q"], np.array([[1.0, 0.5], [0.5, 1.0]]))  # definite: accepted


def test_unknown_preset_lists_names():
    names = r"\['ukf', 'svd-ukf', 'aukf', 'asvd-ukf', 'robust-ukf', 'ekf'\]"
    with pytest.raises(ValueError, match=r"allowed names: " + names):
        mk("asvd")
    assert filters.list_filters() == ["ukf", "svd-ukf", "aukf", "asvd-ukf", "robust-ukf", "ekf"]


def test_bad_step_arguments():
    f = mk(x0=np.tile(X0, (2, 1)))
    with pytest.raises(ValueError, match=r"u must have shape \(2, m\).*got shape \(3,\)"):
        f.predict(np.zeros(3))
    with pytest.raises(ValueError, match=r"u must be finite; got NaN/inf in batch rows \[1\]"):
        f.predict(np.array([0.0, np.nan]))
    f.predict(np.zeros(2))
    with pytest.raises(ValueError, match=r"u must have 1 columns"):
        f.predict(np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"y must have shape \(2, 1\)"):
        f.update(np.zeros(3))
    with pytest.raises(ValueError, match=r"got inf in batch rows \[0\]"):
        f.update(np.array([np.inf, 0.0]))
    with pytest.raises(RuntimeError, match="predict"):
        mk().update(0.0)


def test_bad_model_outputs():
    f = make_filter("ukf", lambda X, u: X[..., :2], HX, X0, D["P0"], D["Q"], D["R"])
    with pytest.raises(ValueError, match=r"fx must return the shape of its input"):
        f.predict()
    g = make_filter("ukf", FX, lambda X: X[..., :2], X0, D["P0"], D["Q"], D["R"])
    g.predict()
    with pytest.raises(ValueError, match=r"hx must return shape \(B, k, p\) = \(1, 7, 1\)"):
        g.update(0.0)
    with pytest.raises(ValueError, match="fx must be a callable"):
        make_filter("ukf", None, HX, X0, D["P0"], D["Q"], D["R"])


def indefinite_batch():
    x0 = np.tile(X0, (5, 1))
    P0 = np.broadcast_to(D["P0"], (5, 3, 3)).copy()
    P0[[2, 4], 1, 2] = P0[[2, 4], 2, 1] = 0.01  # not positive definite in rows 2 and 4
    return x0, P0


def test_cholesky_failure_raises_linalgerror_naming_rows():
    x0, P0 = indefinite_batch()
    f = mk_indefinite(x0=x0, P0=P0)
    with pytest.raises(CholeskyError, match=r"predict.*rows \[2, 4\]") as info:
        f.predict(np.zeros(5))
    assert isinstance(info.value, np.linalg.LinAlgError)
    assert info.value.rows == (2, 4) and info.value.step == "predict"
    np.testing.assert_array_equal(f.P, P0)  # nothing changed
    # the SVD variant carries on
    g = mk_indefinite("svd-ukf", x0=x0, P0=P0)
    g.step(np.full(5, -3.0), np.zeros(5))
    assert np.all(np.isfinite(g.x)) and np.all(np.isfinite(g.P))


def test_cholesky_failure_single_filter_and_update_step():
    P0 = D["P0"].copy()
    P0[1, 2] = P0[2, 1] = 0.01
    with pytest.raises(CholeskyError, match=r"rows \[0\]"):
        mk_indefinite(P0=P0).predict(0.0)
    with pytest.raises(ValueError, match="P0 must be positive semidefinite"):
        mk(P0=P0)
    # innovation covariance not positive definite (p = 2, an R that became indefinite after construction, which
    # refuses it): fails in update
    R = np.array([[0.02, 0.05], [0.05, 0.02]])
    f = make_filter("ukf", FX, lambda X: X[..., :2], X0, D["P0"], D["Q"], 0.02 * np.eye(2))
    f.R = R[None]
    f.predict(0.0)
    with pytest.raises(CholeskyError, match=r"innovation covariance.*failed in update") as info:
        f.update(np.array([[-3.0, 0.07]]))
    assert info.value.step == "update"
    g = make_filter("ukf", FX, lambda X: X[..., :2], np.tile(X0, (2, 1)), D["P0"], D["Q"], 0.02 * np.eye(2),
                    on_failure="mark")
    g.R = np.stack([R, 0.02 * np.eye(2)])
    g.predict(np.zeros(2))
    g.update(np.array([[-3.0, 0.07], [-3.0, 0.07]]))
    np.testing.assert_array_equal(g.diverged, [True, False])
    np.testing.assert_array_equal(g.x[0], g.x_prior[0])
    assert not np.array_equal(g.x[1], g.x_prior[1])


def test_on_failure_mark_marks_only_those_rows():
    x0, P0 = indefinite_batch()
    f = mk_indefinite(x0=x0, P0=P0, on_failure="mark")
    ok = [0, 1, 3]
    g = mk(x0=x0[ok], P0=P0[ok])
    rng = np.random.default_rng(0)
    for _ in range(30):
        y = -3.0 + 0.1 * rng.normal(size=5)
        u = 0.1 * rng.normal(size=5)
        f.step(y, u)
        g.step(y[ok], u[ok])
    np.testing.assert_array_equal(f.diverged, [False, False, True, False, True])
    np.testing.assert_allclose(f.x[ok], g.x, atol=1e-12)
    np.testing.assert_allclose(f.P[ok], g.P, atol=1e-12)
    np.testing.assert_array_equal(f.x[[2, 4]], x0[[2, 4]])  # frozen
    np.testing.assert_array_equal(f.P[[2, 4]], P0[[2, 4]])
    assert np.all(np.isfinite(f.x)) and np.all(np.isfinite(f.P))
    assert np.all(np.isnan(f.y[[2, 4]]))


def test_non_finite_model_output():
    def fx(X, u):
        out = FX(X, u)
        out[1] = np.nan
        return out

    x0 = np.tile(X0, (3, 1))
    for name in ("ukf", "svd-ukf"):
        f = make_filter(name, fx, HX, x0, D["P0"], D["Q"], D["R"])
        with pytest.raises(NonFiniteError, match=r"rows \[1\]"):
            f.predict(np.zeros(3))
        g = make_filter(name, fx, HX, x0, D["P0"], D["Q"], D["R"], on_failure="mark")
        g.step(np.full(3, -3.0), np.zeros(3))
        np.testing.assert_array_equal(g.diverged, [False, True, False])
        assert np.all(np.isfinite(g.x)) and np.all(np.isfinite(g.P))


def test_config_object_and_overrides():
    cfg = SigmaPointConfig(sqrt="svd", noise="sage-husa")
    f = filters.SigmaPointFilter(fx=FX, hx=HX, x0=X0, P0=D["P0"], Q=D["Q"], R=D["R"], config=cfg, b=0.96)
    assert f.config.sqrt == "svd" and f.config.b == 0.96 and cfg.b == 0.97
    with pytest.raises(TypeError):
        filters.SigmaPointFilter(FX, HX, X0, D["P0"], D["Q"], D["R"])  # keyword-only


@pytest.mark.parametrize("name", ["ukf", "svd-ukf", "aukf", "asvd-ukf", "robust-ukf", "ekf"])
def test_a_numerically_singular_innovation_covariance_is_a_documented_failure(name):
    # rank-one H P H^T plus R at the float minimum: Cholesky may pass, LAPACK's inverse then hits an exact zero
    # pivot; the filter raises its own error naming the step, or marks the rows and keeps their state finite
    F = np.eye(3) * 0.97
    fx, hx = (lambda X, u: X @ F.T), (lambda X: X @ np.ones((2, 3)).T)
    for mode in ("mark", "raise"):
        f = make_filter(name, fx, hx, np.zeros((2, 3)), np.eye(3), 1e-3 * np.eye(3), 1e-300 * np.eye(2),
                        on_failure=mode)
        with np.errstate(all="ignore"):
            try:
                for _ in range(3):
                    f.predict(np.zeros((2, 1)))
                    f.update(np.ones((2, 2)))
            except (CholeskyError, NonFiniteError) as exc:
                assert mode == "raise" and exc.step == "update"
                continue
        assert np.isfinite(f.x).all() and np.isfinite(f.P).all()
        assert f.diverged.all() or name in ("svd-ukf", "asvd-ukf")  # the SVD root: a pseudo-inverse takes it
