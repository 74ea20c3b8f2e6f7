"""Baselines, the Controller protocol, references and the normalised-action helpers."""

import numpy as np
import pytest

from needle_gym.controllers import (
    DEFAULT_PD_GAINS,
    ConstantReference,
    Controller,
    FeedbackLinearization,
    OpenLoop,
    PDController,
    Resettable,
    SinusoidReference,
    from_normalized_action,
    reset_controller,
    to_normalized_action,
)
from needle_gym.plant import kinematics as dynamics

S0 = np.array([-3.0, np.deg2rad(4.0), np.deg2rad(15.0)])


def run_env_like(ctrl, n_steps=1500, dt=0.1, kappa=dynamics.K_NOMINAL, batch=1):
    s = np.tile(S0, (batch, 1))
    for i in range(n_steps):
        s = dynamics.step_reduced(s, kappa, ctrl(s, i * dt), dt, substeps=2)
    return s


def test_everything_satisfies_the_protocol():
    for ctrl in (FeedbackLinearization(), PDController(), OpenLoop()):
        assert isinstance(ctrl, Controller)
        assert ctrl(np.tile(S0, (4, 1)), 0.0).shape == (4,)


def test_reset_controller_calls_the_hook_only_when_present():
    class Stateful:
        def __init__(self):
            self.batch = None

        def __call__(self, states, t):
            return np.zeros(len(states))

        def reset(self, batch_size):
            self.batch = batch_size

    c = Stateful()
    assert isinstance(c, Resettable) and not isinstance(PDController(), Resettable)
    reset_controller(c, 5)
    assert c.batch == 5
    reset_controller(PDController(), 5)  # no hook: nothing happens
    with pytest.raises(ValueError, match="batch_size"):
        reset_controller(c, -1)


def test_pd_default_gains_and_linearised_poles():
    kp, kd, kg = DEFAULT_PD_GAINS
    np.testing.assert_allclose([kp, kd, kg], [0.122, 3.66, 0.3], rtol=1e-12)
    np.testing.assert_allclose(np.poly(PDController().linearized_poles()), np.poly([-0.1] * 3), atol=1e-12)
    # PD on x alone (no orientation damping) is not asymptotically stable: the s^2 coefficient is zero
    assert np.max(PDController(k_gamma=0.0).linearized_poles().real) > 0


def test_pd_regulates_from_the_paper_start_state():
    s = run_env_like(PDController(), kappa=dynamics.K_NOMINAL * np.array([0.9, 1.0, 1.1]), batch=3)
    assert np.all(np.abs(s[:, 0]) < 0.05)


def test_pd_law_and_saturation():
    ctrl = PDController(kp=1.0, kd=2.0, k_gamma=3.0, u_max=10.0, reference=ConstantReference(1.0))
    s = np.array([[2.0, 0.3, -0.2]])
    expected = -1.0 * (2.0 - 1.0) - 2.0 * np.sin(0.3) - 3.0 * np.sin(-0.2)
    np.testing.assert_allclose(ctrl(s, 0.0), [expected])
    assert PDController()(np.array([[1e308, 0.0, 0.0], [-1e308, 0, 0]]), 0.0).tolist() == [-0.5, 0.5]


@pytest.mark.parametrize(
    "kwargs, match",
    [({"kp": -1.0}, "kp"), ({"kd": np.nan}, "kd"), ({"k_gamma": "x"}, "k_gamma"), ({"u_max": 0}, "u_max"),
     ({"reference": 1}, "reference")],
)
def test_pd_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PDController(**kwargs)


def test_open_loop_constant_and_schedule():
    s = np.tile(S0, (3, 1))
    np.testing.assert_array_equal(OpenLoop()(s, 0.0), np.zeros(3))
    np.testing.assert_array_equal(OpenLoop(0.2)(s, 1.0), np.full(3, 0.2))
    sched = OpenLoop(lambda t: np.sin(t), u_max=0.5)
    t = np.array([0.0, np.pi / 6, np.pi / 2])
    np.testing.assert_allclose(sched(s, t), [0.0, 0.5, 0.5])  # sin(pi/6) = 0.5, sin(pi/2) = 1 clipped
    # zero rotation: the needle follows its natural arc, dbeta/dt = k sin(gamma0) > 0 keeps x growing
    assert run_env_like(OpenLoop(), n_steps=300)[0, 0] > S0[0]
    with pytest.raises(ValueError, match="u must be finite with"):
        OpenLoop(1.0)
    with pytest.raises(ValueError, match="u must be"):
        OpenLoop("fast")
    with pytest.raises(ValueError, match="non-finite"):
        OpenLoop(lambda t: np.nan * t)(s, t)
    with pytest.raises(ValueError, match="states"):
        OpenLoop()(np.zeros(3), 0.0)


def test_normalized_action_roundtrip_and_clipping():
    a = to_normalized_action(np.array([-1.0, -0.25, 0.0, 0.25, 1.0]), 0.5)
    assert a.dtype == np.float32
    np.testing.assert_allclose(a, [-1.0, -0.5, 0.0, 0.5, 1.0])
    np.testing.assert_allclose(from_normalized_action(a, 0.5), [-0.5, -0.25, 0.0, 0.25, 0.5])
    assert to_normalized_action(0.1, 0.5, dtype=np.float64).dtype == np.float64
    with pytest.raises(ValueError, match="u_max"):
        to_normalized_action(0.1, 0.0)
    with pytest.raises(ValueError, match="u must be finite"):
        to_normalized_action(np.nan, 0.5)
    with pytest.raises(ValueError, match="u_max"):
        from_normalized_action(0.1, -1.0)


def test_sinusoid_reference_derivatives():
    ref = SinusoidReference(amplitude=0.7, period=50.0, offset=0.3, phase=0.4)
    t = np.linspace(0.0, 100.0, 20001)
    r = ref(t)
    assert r.shape == (t.size, 4)
    h = t[1] - t[0]
    for i in range(3):
        np.testing.assert_allclose(np.gradient(r[:, i], h)[1:-1], r[1:-1, i + 1], atol=1e-5)
    assert ref(1.0).shape == (4,)
    np.testing.assert_array_equal(ConstantReference(2.0)(np.zeros(2)), [[2.0, 0, 0, 0]] * 2)
    with pytest.raises(ValueError, match="period"):
        SinusoidReference(period=0.0)
    with pytest.raises(ValueError, match="value"):
        ConstantReference(np.inf)


def test_step_reference_and_make_reference():
    from needle_gym.controllers.references import REFERENCES, StepReference, make_reference

    ref = StepReference(before=-1.0, after=2.5, t_step=10.0)
    np.testing.assert_array_equal(ref(np.array([0.0, 9.99, 10.0, 50.0])),
                                  [[-1.0, 0, 0, 0], [-1.0, 0, 0, 0], [2.5, 0, 0, 0], [2.5, 0, 0, 0]])
    assert ref.at(9.99) == (-1.0, 0.0) and ref.at(10.0) == (2.5, 0.0)
    with pytest.raises(ValueError, match="t_step"):
        StepReference(t_step=np.nan)
    assert sorted(REFERENCES) == ["regulate", "sinusoid", "step"]
    assert make_reference("step") == StepReference() and make_reference("regulate") == ConstantReference()
    assert make_reference(ref) is ref
    with pytest.raises(ValueError, match="reference must be one of"):
        make_reference("bogus")
    with pytest.raises(ValueError, match=r"__call__\(t\) and at\(t\)"):
        make_reference(lambda t: t)  # no at(t)
