"""The paper's sigma points (MODEL.md 5.1): its settings alpha = 1, beta = 1, eta = 0 give, for n = 3,
lambda = 0, Wm_0 = 0, Wc_0 = 1, Wm_i = Wc_i = 1/6 and the spread c = sqrt(3): every preset of the paper uses them."""

import math

import numpy as np
import pytest

from needle_gym.filters import make_filter


@pytest.mark.parametrize("name", ["ukf", "svd-ukf", "aukf", "asvd-ukf"])
def test_the_paper_presets_use_the_papers_points(name):
    f = make_filter(name, lambda X, u: X, lambda X: X[..., :1], np.zeros((1, 3)), np.eye(3), 0.01 * np.eye(3),
                    0.02 * np.eye(1))
    w = f.weights
    assert w.lam == 0.0 and w.scale == math.sqrt(3.0)
    np.testing.assert_array_equal(f.Wm, [0.0] + [1 / 6] * 6)
    np.testing.assert_array_equal(f.Wc, [1.0] + [1 / 6] * 6)
