"""The curvature-limit-aware FL's cascaded saturated law, written out for one state, against the controller:
with a moving reference, where r'' and r''' enter through z3*; and its ``uses_curvature`` flag."""

import numpy as np
import pytest

from needle_gym.controllers import K_NOMINAL, BoundedFeedbackLinearization, SinusoidReference
from needle_gym.controllers.references import evaluate_reference


def _bounded_law(ctrl, s, t, k):
    """The cascaded saturated law of controllers/bounded_fl.py written out for one state."""
    x, beta, gamma = s
    r = evaluate_reference(ctrl.reference, np.atleast_1d(t))[0]  # [r, r', r'', r''']
    z = np.array([x, np.sin(beta), k * np.cos(beta) * np.sin(gamma)])
    e = z - r[:3]
    k0, k1, k2 = ctrl.K[0]
    w_lin = -(k0 * e[0] + k1 * e[1]) / k2
    L = ctrl.rho * k * np.cos(beta)
    z3_star = np.clip(r[2] + w_lin, -L, L)
    v = r[3] - k2 * (z[2] - z3_star)
    u = (k * k * np.sin(beta) + v) / (k * np.cos(beta) * np.cos(gamma))
    return float(np.clip(u, -ctrl.u_max, ctrl.u_max)), abs(r[2] + w_lin) > L


def test_the_saturated_branch_follows_a_moving_reference_as_written():
    ref = SinusoidReference(amplitude=1.5, period=40.0)
    ctrl = BoundedFeedbackLinearization(poles=(-0.3,) * 3, rho=0.6, reference=ref, u_max=5.0)
    rng = np.random.default_rng(3)
    saturated = 0
    for _ in range(60):
        s = np.array([rng.uniform(-8, 8), rng.uniform(-0.4, 0.4), rng.uniform(-0.6, 0.6)])
        t = rng.uniform(0, 80)
        u_ref, sat = _bounded_law(ctrl, s, t, K_NOMINAL)
        saturated += sat
        assert ctrl(s[None], t)[0] == pytest.approx(u_ref, rel=1e-10, abs=1e-12)
    assert saturated > 20  # most draws are in the saturated branch, where r'' and r''' enter through z3*


@pytest.mark.parametrize("bad", ["yes", 1, None])
def test_uses_curvature_must_be_a_bool(bad):
    with pytest.raises(ValueError, match="uses_curvature must be True or False"):
        BoundedFeedbackLinearization(uses_curvature=bad)
    assert BoundedFeedbackLinearization(uses_curvature=np.bool_(True)).uses_curvature is True
