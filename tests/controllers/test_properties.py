"""Property tests: every controller returns finite, bounded actions for every finite state."""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from needle_gym.controllers import (
    ConstantReference,
    FeedbackLinearization,
    OpenLoop,
    PDController,
    SinusoidReference,
    StepReference,
    from_normalized_action,
    to_normalized_action,
)

HALF_PI = np.pi / 2

finite = st.floats(allow_nan=False, allow_infinity=False)
near_singular = st.sampled_from([-HALF_PI, HALF_PI, -3 * HALF_PI, 3 * HALF_PI]).flatmap(
    lambda c: st.floats(-1e-6, 1e-6).map(lambda d: c + d)
)
exact_singular = st.sampled_from([HALF_PI, -HALF_PI, np.nextafter(HALF_PI, 0.0), np.nextafter(HALF_PI, 2.0)])
angle = st.one_of(near_singular, exact_singular, st.floats(-10.0, 10.0), finite)
state = st.tuples(st.one_of(finite, st.floats(-10.0, 10.0)), angle, angle)
states = st.lists(state, min_size=1, max_size=6).map(lambda rows: np.array(rows, dtype=np.float64))

CONTROLLERS = [
    FeedbackLinearization(),
    FeedbackLinearization(u_max=0.05, reference=SinusoidReference(amplitude=1e6, period=1.0)),
    FeedbackLinearization(poles=(-10.0, -20.0, -30.0), u_max=2.0),
    FeedbackLinearization(Q=np.diag([1e6, 1.0, 1.0]), R=1e-6, curvature=1e-9, denominator_floor=1e-9),
    PDController(),
    PDController(kp=1e300, kd=1e300, k_gamma=1e300, u_max=3.0),
    OpenLoop(lambda t: 1e300 * np.sin(t)),
]


@settings(max_examples=300, deadline=None)
@given(s=states, t=st.one_of(finite, st.floats(0.0, 1e3)), which=st.integers(0, len(CONTROLLERS) - 1))
def test_actions_finite_and_bounded_for_any_finite_state(s, t, which):
    ctrl = CONTROLLERS[which]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow / invalid-value warnings either
        u = ctrl(s, t)
    assert u.shape == (s.shape[0],)
    assert np.all(np.isfinite(u))
    assert np.all(np.abs(u) <= ctrl.u_max)


# ---------------------------------------------------- fuzzing: bad inputs raise a named ValueError (issue 13)

BAD_STATES = [
    ("bool", np.zeros((2, 3), dtype=bool)), ("complex", np.zeros((2, 3)) + 1j), ("str", np.zeros((2, 3)).astype(str)),
    ("object", np.zeros((2, 3), dtype=object)), ("None", None), ("text", "abc"), ("ragged", [[0.0, 0.0], [0.0]]),
    ("1-d", np.zeros(3)), ("wrong width", np.zeros((2, 4))), ("3-d", np.zeros((1, 2, 3))), ("nan", [[np.nan, 0, 0]]),
    ("inf", [[0.0, np.inf, 0.0]]), ("-inf", [[0.0, 0.0, -np.inf]]),
]
BAD_TIMES = [("nan", np.nan), ("inf", np.inf), ("str", "1.0"), ("bool", True), ("complex", 1j), ("None", None),
             ("wrong length", np.zeros(7)), ("2-d", np.zeros((2, 1))), ("object", np.array([0.0, 1.0], dtype=object))]
BAD_CURVATURES = [("str", "0.01"), ("bool", True), ("complex", 0.01j), ("zero", 0.0), ("negative", -0.01),
                  ("nan", np.nan), ("inf", np.inf), ("wrong length", np.full(7, 0.01)), ("None-like", [None, None])]


@settings(max_examples=200, deadline=None)
@given(which=st.integers(0, len(CONTROLLERS) - 1), bad=st.sampled_from(BAD_STATES), t=st.floats(0.0, 1e3))
def test_bad_states_raise_value_error_naming_states(which, bad, t):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a ComplexWarning (imaginary part dropped) is not an answer either
        with pytest.raises(ValueError, match="states"):
            CONTROLLERS[which](bad[1], t)


@settings(max_examples=200, deadline=None)
@given(which=st.integers(0, len(CONTROLLERS) - 1), bad=st.sampled_from(BAD_TIMES))
def test_bad_times_raise_value_error_naming_t(which, bad):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=r"\bt\b"):
            CONTROLLERS[which](np.zeros((2, 3)), bad[1])


@settings(max_examples=50, deadline=None)
@given(s=states, bad=st.sampled_from(BAD_CURVATURES))
def test_bad_curvatures_at_call_time_raise_value_error(s, bad):
    with pytest.raises(ValueError, match="curvature"):
        FeedbackLinearization()(s, 0.0, curvature=bad[1])


@settings(max_examples=80, deadline=None)
@given(s=states, t=st.one_of(finite, st.floats(0.0, 1e3)),
       k=st.one_of(st.floats(1e-12, 1e6), st.lists(st.floats(1e-300, 1e300), min_size=1, max_size=1)))
def test_feedback_linearization_with_any_positive_curvature_is_finite_and_bounded(s, t, k):
    k = np.full(s.shape[0], k[0]) if isinstance(k, list) else k
    ctrl = CONTROLLERS[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        u = ctrl(s, t, curvature=k)
    assert np.isfinite(u).all() and (np.abs(u) <= ctrl.u_max).all()


BAD_NUMBERS = ["0.5", True, np.True_, 1j, None, np.nan, np.inf, -1.0, 0.0, [0.5], np.array([0.5, 0.5])]


@settings(max_examples=200, deadline=None)
@given(value=st.sampled_from(BAD_NUMBERS), where=st.sampled_from([
    ("FeedbackLinearization", "u_max"), ("FeedbackLinearization", "curvature"),
    ("FeedbackLinearization", "denominator_floor"), ("PDController", "u_max"), ("PDController", "kp"),
    ("PDController", "kd"), ("PDController", "k_gamma"), ("OpenLoop", "u_max"), ("OpenLoop", "u"),
    ("SinusoidReference", "amplitude"), ("SinusoidReference", "period"), ("SinusoidReference", "offset"),
    ("ConstantReference", "value"), ("StepReference", "t_step"), ("to_normalized_action", "u_max"),
]))
def test_bad_parameters_raise_value_error_naming_them(value, where):
    cls, name = where
    allowed_non_positive = ("kp", "kd", "k_gamma", "amplitude", "offset", "value", "t_step", "u")
    if isinstance(value, float) and value in (0.0, -1.0) and name in allowed_non_positive:
        return  # (zero / negative are allowed there)
    if cls == "OpenLoop" and name == "u" and isinstance(value, np.ndarray):
        return
    make = {"FeedbackLinearization": FeedbackLinearization, "PDController": PDController,
            "OpenLoop": lambda **kw: OpenLoop(kw.pop("u", 0.0), **kw), "SinusoidReference": SinusoidReference,
            "ConstantReference": ConstantReference, "StepReference": StepReference,
            "to_normalized_action": lambda u_max: to_normalized_action(0.1, u_max)}[cls]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=name):
            make(**{name: value})


@settings(max_examples=200, deadline=None)
@given(u=st.one_of(finite, st.lists(finite, min_size=0, max_size=5)), u_max=st.floats(1e-300, 1e300))
def test_normalized_action_round_trip_is_finite_and_within_bounds(u, u_max):
    a = to_normalized_action(u, u_max)
    assert np.isfinite(a).all() and (np.abs(a) <= 1.0).all()
    back = from_normalized_action(a, u_max)
    assert np.isfinite(back).all() and (np.abs(back) <= u_max * (1 + 1e-6)).all()


@pytest.mark.parametrize("fn", [to_normalized_action, from_normalized_action])
@pytest.mark.parametrize("bad", ["0.3", True, np.array([0.1], dtype=object), 0.1 + 1j, None, [np.nan], [np.inf]])
def test_normalized_action_refuses_non_real_or_non_finite(fn, bad):
    """Regression: "0.3", True and object arrays were parsed as numbers, complex lost its imaginary part."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError):
            fn(bad)


@pytest.mark.parametrize("ref", [SinusoidReference(), ConstantReference(1.0), StepReference()])
@pytest.mark.parametrize("bad", [np.nan, np.array([0.0, np.inf]), "1.0", True, 1j])
def test_references_refuse_bad_times(ref, bad):
    """Regression: SinusoidReference()(nan) returned NaN silently; t='1.0' and True were parsed as times."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=r"\bt\b"):
            ref(bad)


def test_regressions_of_the_controller_fuzzing():
    """Each was accepted before: bool states (taken as 0/1), a bool or text u_max, curvature or gain, a complex
    amplitude, a bool period, an open-loop schedule returning complex values (imaginary part dropped with a
    warning), text Q / R / poles of the LQR and pole-placement designs."""
    with pytest.raises(ValueError, match="states"):
        FeedbackLinearization()(np.zeros((1, 3), dtype=bool), 0.0)
    for kw in ({"u_max": "0.5"}, {"u_max": True}, {"curvature": "0.01"}, {"curvature": True}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            FeedbackLinearization(**kw)
    for kw in ({"kp": "1"}, {"kd": True}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            PDController(**kw)
    with pytest.raises(ValueError, match="amplitude"):
        SinusoidReference(amplitude=1j)
    with pytest.raises(ValueError, match="period"):
        SinusoidReference(period=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="u"):
            OpenLoop(lambda t: 0.1 + 1j * t)(np.zeros((2, 3)), 1.0)
    for u in ("0.1", True):
        with pytest.raises(ValueError, match="u must be a finite number"):
            OpenLoop(u)
    with pytest.raises(ValueError, match="Q"):
        FeedbackLinearization(Q=np.full((3, 3), "1"))
    with pytest.raises(ValueError, match="poles"):
        FeedbackLinearization(poles=["-1", "-2", "-3"])
