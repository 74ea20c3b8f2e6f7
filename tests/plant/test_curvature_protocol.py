"""Every curvature model keeps the contract of ``CurvatureModel``: the same signatures, and one formula for a
single env (Python floats) and a batch (arrays), so a batch row equals the single env's value bit for bit."""

import inspect

import numpy as np
import pytest

from needle_gym.plant import curvature as C
from needle_gym.plant.backend import NUMPY, SCALAR
from needle_gym.plant.scenarios import Scenario

MODELS = [C.Nominal(), C.ConstantOffset(5.0), C.PerStep(3.0), C.Drift(5.0, tau=4.0),
          C.TissueLayers((0.0, 20.0, 50.0), (1.0, 0.75, 1.5)), C.LogUniformRadius(50.0, 300.0), C.Scaled(2.4)]


def test_every_model_of_the_module_is_listed_here():
    classes = {n for n, v in vars(C).items() if inspect.isclass(v) and v.__module__ == C.__name__
               and n != "CurvatureModel"}
    assert classes == {type(m).__name__ for m in MODELS}


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
def test_the_signatures_are_the_protocols(model):
    assert isinstance(model, C.CurvatureModel)
    for name in ("init", "step"):
        want = list(inspect.signature(getattr(C.CurvatureModel, name)).parameters)[1:]
        assert list(inspect.signature(getattr(model, name)).parameters) == want


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
def test_a_batch_row_equals_the_float_path(model):
    rng = np.random.default_rng(7)
    u0, n0, u, n = rng.random(5), rng.normal(size=5), rng.random(5), rng.normal(size=5)
    depth, kappa = np.array([0.0, 10.0, 20.0, 35.0, 80.0]), 1 / 122.0
    state = model.init(u0, n0, NUMPY)
    k_batch, new_batch = model.step(state + 0.0 * depth, kappa, 3.0, depth, u, n, 0.1, NUMPY)
    for i in range(5):
        s_i = model.init(float(u0[i]), float(n0[i]), SCALAR)
        k_i, new_i = model.step(s_i, kappa, 3.0, float(depth[i]), float(u[i]), float(n[i]), 0.1, SCALAR)
        assert k_i == k_batch[i] and new_i == np.broadcast_to(new_batch, (5,))[i]
        assert k_i > 0


def test_a_scenario_refuses_what_is_not_a_curvature_model():
    with pytest.raises(TypeError, match="curvature must be a curvature model"):
        Scenario("x", "y", curvature=0.05)
