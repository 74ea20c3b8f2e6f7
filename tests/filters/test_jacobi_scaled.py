"""``jacobi_eigh`` warm-started (``V0``) on matrices whose squared entries would over- or underflow: the rows are
scaled by a power of two first, and the eigenvalues still match LAPACK's of the unscaled matrix, scaled back."""

import numpy as np
import pytest

from needle_gym.filters import linalg


@pytest.mark.parametrize("scale", [1e200, 1e-200])
def test_a_warm_started_decomposition_of_a_huge_or_tiny_matrix_matches_lapack(scale):
    rng = np.random.default_rng(0)
    A = rng.normal(size=(2, 3, 3))
    P = A @ A.transpose(0, 2, 1)
    E = rng.normal(size=(2, 3, 3))
    V0 = np.linalg.eigh(P + 0.1 * (E + E.transpose(0, 2, 1)))[1]  # the basis of a nearby matrix, not P's own
    w, V = linalg.jacobi_eigh(P * scale, V0=V0)
    np.testing.assert_allclose(np.sort(np.asarray(w), axis=1) / scale, np.linalg.eigvalsh(P), rtol=1e-12,
                               atol=1e-12)
    V = np.asarray(V)
    np.testing.assert_allclose(V @ np.apply_along_axis(np.diag, 1, np.asarray(w) / scale) @ V.transpose(0, 2, 1), P,
                               atol=1e-12)
