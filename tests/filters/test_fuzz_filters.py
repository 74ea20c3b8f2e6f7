"""Hypothesis fuzzing of the ``needle_gym.filters`` package's public API (issue 13, "Fuzzing and soak").

Constructor arguments (``x0, P0, Q, R``, the model callables, the options of every preset of
:func:`needle_gym.filters.make_filter`) and ``predict`` / ``update`` inputs of every shape, dtype (object, str, complex,
bool), NaN/inf and 1e300 values, at batch sizes 1..5. The property (filters/errors.py, filters/validation.py): a call
either raises ``ValueError`` / ``TypeError`` naming the argument, or one of the package's
:class:`needle_gym.filters.FilterDivergedError` s naming the step, or it returns, and then every number the filter holds
(``x``, ``P``) is finite, except rows marked in ``diverged`` with ``on_failure="mark"``, which keep their last
finite estimate. A NaN in a measurement row means "no measurement for that row" (``x = x-``, ``P = P-``).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from needle_gym import filters
from needle_gym.filters import FilterDivergedError, make_filter

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def linear_model(n: int, p: int, scale: float = 1.0):
    """A batched linear model: ``x' = F x + b u`` (F a shear), ``y = x[:p]`` (the callables' interface)."""
    F = np.eye(n) + 0.1 * np.eye(n, k=1)

    def fx(X, u):
        out = X @ F.T
        if u is not None:
            out = out + 0.1 * scale * u[..., :1]
        return out

    def hx(X):
        return scale * X[..., :p]

    return fx, hx


PRESETS = filters.list_filters()
ROBUST = st.fixed_dictionaries({}, optional={
    "gate": st.sampled_from([None, 0.99, 0.9999]),
    "weighting": st.sampled_from([None, "huber", "student-t"]),
    "noise": st.sampled_from([None, "vb"]),
})


@st.composite
def setups(draw):
    """A valid filter setup: preset, sizes, arrays and options."""
    name = draw(st.sampled_from(PRESETS))
    B, n = draw(st.integers(1, 5)), draw(st.integers(1, 3))
    p = draw(st.integers(1, n))
    opts = {"on_failure": draw(st.sampled_from(["raise", "mark"]))}
    if name in ("ukf", "svd-ukf", "ekf"):
        opts.update(draw(ROBUST))
    elements = st.floats(-1e3, 1e3)
    x0 = np.array(draw(st.lists(st.lists(elements, min_size=n, max_size=n), min_size=B, max_size=B)))
    var = draw(st.floats(1e-6, 1e3))
    return dict(name=name, B=B, n=n, p=p, x0=x0, P0=var * np.eye(n), Q=1e-3 * np.eye(n), R=0.1 * np.eye(p),
                opts=opts)


def build(s, **replace):
    kw = {k: s[k] for k in ("x0", "P0", "Q", "R")}
    kw.update(replace)
    fx, hx = replace.pop("model", None) or linear_model(s["n"], s["p"])
    kw.pop("model", None)
    return make_filter(s["name"], fx, hx, kw["x0"], kw["P0"], kw["Q"], kw["R"], **s["opts"])


def bad_array(shape):
    """Values for an array argument of ``shape``: wrong dtypes, shapes, NaN/inf, huge, and well-formed ones."""
    good = np.ones(shape)
    return st.sampled_from([
        ("complex", good.astype(complex)), ("complex-imag", good + 1j), ("bool", good.astype(bool)),
        ("str", good.astype(str)), ("object", good.astype(object)), ("None", None), ("dict", {"a": 1}),
        ("text", "abc"), ("ragged", [[1.0], [1.0, 2.0]]), ("nan", np.full(shape, np.nan)),
        ("inf", np.full(shape, np.inf)), ("-inf", np.full(shape, -np.inf)), ("huge", np.full(shape, 1e300)),
        ("tiny", np.full(shape, 1e-300)), ("wrong-shape", np.ones(shape + (7,))), ("empty", np.ones((0,) + shape)),
        ("scalar", 1.0), ("int", np.ones(shape, dtype=np.int64)), ("float32", good.astype(np.float32)),
        ("good", good),
    ])


#: The values of bad_array a constructor may accept (all real, finite and of the right shape or a scalar).
ACCEPTED = ("good", "int", "float32", "huge", "tiny", "scalar")


def check_state(f):
    """The filter's numbers are finite, except diverged rows (which must keep a finite estimate too)."""
    assert np.isfinite(f.x).all(), (f.x, f.diverged)
    assert np.isfinite(f.P).all(), (f.P, f.diverged)


def documented(exc: BaseException, name: str | None) -> bool:
    """``exc`` is a documented error: ValueError/TypeError naming ``name`` or a FilterDivergedError naming its
    step and rows."""
    if isinstance(exc, FilterDivergedError):
        return exc.step in ("predict", "update") and str(exc.step) in str(exc)
    if isinstance(exc, (ValueError, TypeError)) and not isinstance(exc, np.linalg.LinAlgError):
        return name is None or name in str(exc)
    return False


def run_steps(f, B, p, steps=3, y=None, u=None):
    for _ in range(steps):
        f.predict(np.zeros((B, 1)) if u is None else u)
        f.update(np.ones((B, p)) if y is None else y)


@FUZZ
@given(s=setups(), arg=st.sampled_from(["x0", "P0", "Q", "R"]), data=st.data())
def test_constructor_arrays_raise_a_named_error_or_give_finite_steps(s, arg, data):
    shape = {"x0": (s["B"], s["n"]), "P0": (s["n"], s["n"]), "Q": (s["n"], s["n"]), "R": (s["p"], s["p"])}[arg]
    label, value = data.draw(bad_array(shape))
    if isinstance(value, np.ndarray) and value.ndim == 2 and value.shape[0] == value.shape[1] and arg != "x0":
        value = value * np.eye(value.shape[0]) if value.dtype.kind in "fiu" else value  # (diagonal: symmetric)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # overflow warnings are allowed, silent NaN is not
        warnings.simplefilter("error", np.exceptions.ComplexWarning)  # a dropped imaginary part is not
        try:
            f = build(s, **{arg: value})
        except Exception as exc:  # noqa: BLE001 - the property is about which exceptions
            assert documented(exc, arg), f"{label}: {type(exc).__name__}: {exc}"
            return
        assert label in ACCEPTED, f"{arg}={label} was accepted"
        try:
            run_steps(f, s["B"], s["p"])
        except Exception as exc:  # noqa: BLE001
            assert documented(exc, None), f"{label}: {type(exc).__name__}: {exc}"
            return
        check_state(f)


@FUZZ
@given(s=setups(), which=st.sampled_from(["y", "u"]), data=st.data())
def test_step_inputs_raise_a_named_error_or_keep_the_filter_finite(s, which, data):
    B, p = s["B"], s["p"]
    label, value = data.draw(bad_array((B, p) if which == "y" else (B, 1)))
    f = build(s)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        warnings.simplefilter("error", np.exceptions.ComplexWarning)
        try:
            run_steps(f, B, p, **{which: value})
        except Exception as exc:  # noqa: BLE001
            assert documented(exc, which), f"{which}={label}: {type(exc).__name__}: {exc}"
            return
    assert label not in ("complex", "complex-imag", "bool", "str", "object", "dict", "text", "inf", "-inf",
                         "ragged", "wrong-shape", "empty") and not (which == "u" and label == "nan"), \
        f"{which}={label} was accepted"
    check_state(f)


@FUZZ
@given(s=setups(), data=st.data())
def test_nan_rows_of_a_measurement_skip_the_update_of_those_rows_only(s, data):
    B, p = s["B"], s["p"]
    skip = np.array(data.draw(st.lists(st.booleans(), min_size=B, max_size=B)))
    y = np.ones((B, p))
    y[skip, data.draw(st.integers(0, p - 1))] = np.nan  # one NaN element marks the whole row
    f = build(s)
    f.predict(np.zeros((B, 1)))
    x_prior, P_prior = f.x.copy(), f.P.copy()
    f.update(y)
    np.testing.assert_array_equal(f.x[skip], x_prior[skip])
    np.testing.assert_array_equal(f.P[skip], P_prior[skip])
    assert np.isnan(f.y[skip]).all()
    check_state(f)
    ref = build(s)  # the rows with a measurement as in a filter given only finite rows
    ref.predict(np.zeros((B, 1)))
    ref.update(np.where(skip[:, None], np.nan, y))
    np.testing.assert_array_equal(ref.x, f.x)


BAD_OPTIONS = {
    "gate": [1.5, 0.0, -0.1, np.nan, "0.99", True, 1j],
    "weighting": ["cauchy", 1, True],
    "huber_k": [0.0, -1.0, np.inf, "3", True],
    "dof": [0.0, np.nan, True],
    "vb_forgetting": [0.0, 1.5, np.nan, True],
    "vb_iterations": [0, 1.5, True, "2", np.float64(2.0)],
    "on_failure": ["ignore", None, True],
    "noise": ["kalman", 1],
    "alpha": [0.0, -1.0, np.nan, True, "1"],
    "b": [0.0, 1.0, np.inf, True],
    "c": [0.0, -2.0, True, None],
    "sqrt": ["qr", None, 1],
    "bogus_option": [1],
}


@FUZZ
@given(name=st.sampled_from(PRESETS), option=st.sampled_from(sorted(BAD_OPTIONS)), data=st.data())
def test_bad_options_raise_value_error_naming_the_option(name, option, data):
    value = data.draw(st.sampled_from(BAD_OPTIONS[option]))
    fx, hx = linear_model(2, 1)
    extra = {"noise": "vb"} if option.startswith("vb_") and option != "noise" else {}
    with pytest.raises((ValueError, TypeError)) as info:
        make_filter(name, fx, hx, np.zeros(2), np.eye(2), 1e-3 * np.eye(2), np.eye(1), **extra, **{option: value})
    assert option in str(info.value)


@FUZZ
@given(s=setups(), which=st.sampled_from(["fx", "hx"]), data=st.data())
def test_model_callables_returning_garbage_raise_or_mark(s, which, data):
    B, n, p = s["B"], s["n"], s["p"]
    fx, hx = linear_model(n, p)
    bad = data.draw(st.sampled_from(["nan", "inf", "huge", "complex", "shape", "str", "list"]))

    def garbage(out):
        if bad == "nan":
            return np.full_like(out, np.nan)
        if bad == "inf":
            return np.full_like(out, np.inf)
        if bad == "huge":
            return np.full_like(out, 1e300)
        if bad == "complex":
            return out + 1j
        if bad == "shape":
            return out[..., :1, :]
        if bad == "str":
            return out.astype(str)
        return out.tolist()  # a nested list of floats: converted (fine)

    model = (lambda X, u: garbage(fx(X, u)), hx) if which == "fx" else (fx, lambda X: garbage(hx(X)))
    f = build(s, model=model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        warnings.simplefilter("error", np.exceptions.ComplexWarning)
        try:
            run_steps(f, B, p)
        except Exception as exc:  # noqa: BLE001
            named = which if bad in ("complex", "str", "shape") else None
            assert documented(exc, named), f"{which} {bad}: {type(exc).__name__}: {exc}"
            assert bad not in ("list",), f"{which} returning a list of floats should work: {exc}"
            return
    assert bad not in ("complex", "str", "shape"), f"{which} returning {bad} was accepted"
    if bad in ("nan", "inf") and s["opts"]["on_failure"] == "raise" and not (which == "hx" and s["name"] == "ekf"):
        pytest.fail(f"{which} returning {bad} neither raised nor was marked")
    check_state(f)
    if bad in ("nan", "inf", "huge"):
        assert f.diverged.all() or bad == "huge" or (which == "hx" and s["name"] == "ekf"), f.diverged


@FUZZ
@given(s=setups(), data=st.data())
def test_reset_rows_arguments(s, data):
    B, n = s["B"], s["n"]
    f = build(s)
    run_steps(f, B, s["p"], steps=1)
    arg = data.draw(st.sampled_from(["x0", "P0", "rows"]))
    label, value = data.draw(bad_array((n,) if arg == "x0" else (n, n) if arg == "P0" else (B,)))
    kw = {"rows": [0], "x0": np.zeros(n), "P0": np.eye(n)}
    kw[arg] = value
    try:
        f.reset_rows(kw["rows"], kw["x0"], kw["P0"])
    except (ValueError, TypeError) as exc:
        assert arg in str(exc) or (arg == "rows" and "row" in str(exc)), exc
        return
    assert label not in ("complex", "complex-imag", "str", "object", "None", "dict", "text", "nan", "inf",
                         "-inf", "ragged") or (arg == "rows" and label in ("None",)), f"{arg}={label} was accepted"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            run_steps(f, B, s["p"], steps=1)
        except FilterDivergedError as exc:  # (e.g. P0 = 1e300 I: overflow in the next step, named)
            assert documented(exc, None)
            return
    check_state(f)


# ------------------------------------------------------------------- regressions: defects the fuzzing found


def _make(name, n=2, p=1, B=2, model=None, P0=1.0, **opts):
    fx, hx = model or linear_model(n, p)
    return make_filter(name, fx, hx, np.zeros((B, n)), P0 * np.eye(n), 1e-3 * np.eye(n), 0.1 * np.eye(p), **opts)


@pytest.mark.parametrize("arg, value", [("x0", np.zeros((2, 2)) + 1j), ("P0", np.eye(2, dtype=bool)),
                                        ("Q", np.full((2, 2), "0.001")), ("R", np.array([[0.1]], dtype=object))])
def test_constructor_refuses_non_real_dtypes(arg, value):
    """complex was cast to real (imaginary part dropped), bool/str/object parsed as numbers."""
    fx, hx = linear_model(2, 1)
    kw = dict(x0=np.zeros((2, 2)), P0=np.eye(2), Q=1e-3 * np.eye(2), R=np.eye(1)) | {arg: value}
    with pytest.raises(TypeError, match=rf"{arg} must hold real numbers .*got dtype"):
        make_filter("ukf", fx, hx, **kw)


@pytest.mark.parametrize("name", ["ukf", "ekf"])
def test_step_inputs_refuse_non_real_dtypes(name):
    f = _make(name)
    with pytest.raises(TypeError, match=r"u must hold real numbers"):
        f.predict(np.ones((2, 1), dtype=bool))
    f.predict(np.zeros((2, 1)))
    with pytest.raises(TypeError, match=r"y must hold real numbers"):
        f.update(np.array([["1.0"], ["2.0"]]))
    with pytest.raises(TypeError, match=r"y must hold real numbers"):
        f.update(np.ones((2, 1)) + 0j)
    fx, _ = linear_model(2, 1)
    g = _make(name, model=(lambda X, u: fx(X, u) + 1j, linear_model(2, 1)[1]))
    with pytest.raises(TypeError, match=r"the value fx returned must hold real numbers"):
        g.predict(np.zeros((2, 1)))


@pytest.mark.parametrize("name", ["robust-ukf", "svd-ukf", "ekf"])
def test_an_update_that_overflows_is_reported_not_returned_as_nan(name):
    """robust-ukf (VB noise) returned a NaN posterior from update, unmarked; the error came at the next predict."""
    opts = {"noise": "vb"} if name != "robust-ukf" else {}
    f = _make(name, P0=1e300, **opts)
    R_before = f.R.copy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        f.predict(np.zeros((2, 1)))
        with pytest.raises(FilterDivergedError) as info:
            f.update(np.ones((2, 1)))
    assert info.value.step == "update" and info.value.rows == (0, 1)
    np.testing.assert_array_equal(f.R, R_before)  # the VB statistics are restored: left as before the call
    g = _make(name, P0=1e300, on_failure="mark", **opts)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        g.predict(np.zeros((2, 1)))
        x_prior = g.x.copy()
        g.update(np.ones((2, 1)))
    assert g.diverged.all()
    np.testing.assert_array_equal(g.x, x_prior)  # frozen at the last finite estimate
    check_state(g)


def test_nan_from_fx_marks_the_row_and_keeps_its_last_estimate():
    """n = 1 with the SVD square root: a NaN prior was not detected in predict, the row was frozen at NaN."""
    fx, hx = linear_model(1, 1)
    nan_fx = (lambda X, u: np.full_like(fx(X, u), np.nan), hx)
    f = _make("asvd-ukf", n=1, B=1, model=nan_fx, on_failure="mark")
    x0 = f.x.copy()
    f.predict(np.zeros((1, 1)))
    assert f.diverged.all()
    np.testing.assert_array_equal(f.x, x0)
    g = _make("asvd-ukf", n=1, B=1, model=nan_fx)
    with pytest.raises(filters.NonFiniteError, match="in predict") as info:
        g.predict(np.zeros((1, 1)))
    assert info.value.step == "predict"


@pytest.mark.parametrize("on_failure", ["raise", "mark"])
def test_sage_husa_with_an_overflowing_residual_is_a_filter_error(on_failure):
    """p > 1: NumPy's eigh raised its own LinAlgError('Eigenvalues did not converge') from inside Sage-Husa."""
    fx, hx = linear_model(3, 3)
    huge = (lambda X, u: np.full_like(fx(X, u), 1e300), hx)
    f = _make("aukf", n=3, p=3, B=2, model=huge, on_failure=on_failure)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        f.predict(np.zeros((2, 1)))
        if on_failure == "raise":
            with pytest.raises(filters.NonFiniteError) as info:
                f.update(np.ones((2, 3)))
            assert info.value.step == "update"
        else:
            f.update(np.ones((2, 3)))
            assert f.diverged.all()
            check_state(f)


@pytest.mark.parametrize("option, value", [("alpha", True), ("c", np.True_), ("gate", np.True_),
                                           ("fd_step", "1e-6"), ("fd_step", True)])
def test_bool_and_text_options_are_refused(option, value):
    """alpha=True etc. were taken as 1.0 (the robust options already refused a bool); fd_step='1e-6' raised an
    unnamed TypeError from math.isfinite."""
    name = "ekf" if option in ("fd_step", "gate") else "ukf"
    with pytest.raises(ValueError, match=option):
        _make(name, **{option: value})


def test_numpy_bool_estimate_mean_is_accepted():
    assert _make("aukf", estimate_mean=np.True_).config.estimate_mean is True


def test_ragged_rows_are_named():
    f = _make("ukf")
    with pytest.raises(ValueError, match="rows must be an int"):
        f.reset_rows([[0], [0, 1]], np.zeros(2), np.eye(2))
