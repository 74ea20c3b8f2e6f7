"""Property tests: every controller returns finite, bounded actions for every finite state."""

import warnings

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import FeedbackLinearization, OpenLoop, PDController, SinusoidReference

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
