"""Feedback linearisation names its design (poles or LQR weights) and refuses ragged poles; its
``compute`` defaults to t = 0."""

import numpy as np
import pytest

from needle_gym.controllers import SinusoidReference


def test_fl_names_its_design_and_refuses_ragged_poles():
    from needle_gym.controllers import FeedbackLinearization

    with pytest.raises(ValueError, match="poles must be 3 numbers"):
        FeedbackLinearization(poles=[-0.1, [-0.2, -0.3]])
    placed = FeedbackLinearization(poles=(-0.1, -0.2, -0.3))
    np.testing.assert_allclose(placed.requested_poles, [-0.1, -0.2, -0.3])
    assert placed.Q is None and "poles=(" in repr(placed) and "Q=" not in repr(placed)
    lqr = FeedbackLinearization(Q=np.diag([1.0, 0.0, 0.0]))
    assert lqr.requested_poles is None and lqr.R == 1.0
    np.testing.assert_array_equal(lqr.Q, np.diag([1.0, 0.0, 0.0]))
    assert "Q=[[1.0, 0.0, 0.0]" in repr(lqr) and lqr.design_method == "lqr"


def test_fl_compute_defaults_to_t_zero():
    from needle_gym.controllers import FeedbackLinearization

    ctrl = FeedbackLinearization(reference=SinusoidReference(amplitude=1.0, period=40.0))
    s = np.array([[-1.0, 0.05, 0.1]])
    np.testing.assert_array_equal(ctrl.compute(s).u, ctrl.compute(s, 0.0).u)
    assert not np.array_equal(ctrl.compute(s).u, ctrl.compute(s, 10.0).u)
