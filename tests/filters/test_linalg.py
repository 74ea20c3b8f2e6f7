"""Small-matrix kernels of needle_gym.filters.linalg and the sigma points built on them."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from needle_gym.filters import linalg, merwe_weights, sigma_points


def _spd(rng, B, n, cond=1e6):
    Qm, _ = np.linalg.qr(rng.normal(size=(B, n, n)))
    w = np.exp(rng.uniform(0, np.log(cond), size=(B, n)))
    return (Qm * w[:, None, :]) @ Qm.swapaxes(-1, -2)


@pytest.mark.parametrize("B", [1, 5, 300])
def test_jacobi_reconstructs_and_matches_lapack(B):
    rng = np.random.default_rng(B)
    P = _spd(rng, B, 3)
    w, V = linalg.jacobi_eigh(P)
    scale = np.abs(P).max(axis=(1, 2))[:, None, None]
    assert np.all(np.abs((V * w[:, None, :]) @ V.swapaxes(-1, -2) - P) <= 1e-14 * scale)
    assert np.abs(V.swapaxes(-1, -2) @ V - np.eye(3)).max() < 1e-14
    wl = np.linalg.eigvalsh(P)
    assert np.all(np.abs(np.sort(w, axis=1) - wl) <= 1e-14 * np.abs(wl).max(axis=1, keepdims=True))


def test_jacobi_indefinite_singular_diagonal_repeated():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(50, 4, 4))
    cases = [
        M + M.swapaxes(-1, -2),  # indefinite
        np.zeros((3, 4, 4)),  # singular
        np.broadcast_to(np.diag([3.0, -1.0, 0.0, 2.0]), (2, 4, 4)).copy(),  # already diagonal
        np.broadcast_to(np.eye(4), (2, 4, 4)).copy(),  # repeated eigenvalues
        np.array([[[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1e-30]]]),  # rank deficient + tiny
    ]
    for P in cases:
        w, V = linalg.jacobi_eigh(P)
        assert np.all(np.isfinite(w)) and np.all(np.isfinite(V))
        rec = (V * w[:, None, :]) @ V.swapaxes(-1, -2)
        assert np.abs(rec - P).max() <= 1e-14 * max(np.abs(P).max(), 1e-300) + 1e-300


@pytest.mark.parametrize("method", ["lapack", "vectorized", "auto"])
@pytest.mark.parametrize("B", [1, 4, 300])
def test_cholesky_methods_agree_and_report_rows(method, B):
    rng = np.random.default_rng(B)
    P = _spd(rng, B, 3)
    L, failed = linalg.cholesky_lower(P, method)
    assert failed is None
    np.testing.assert_allclose(L, np.linalg.cholesky(P), rtol=0, atol=1e-13 * np.abs(P).max())
    bad_rows = [0] if B == 1 else [1, B - 1]
    P[bad_rows, 2, 2] = -1.0
    L, failed = linalg.cholesky_lower(P, method)
    assert list(np.flatnonzero(failed)) == bad_rows
    assert np.all(L[bad_rows] == 0.0)
    good = np.setdiff1d(np.arange(B), bad_rows)
    if good.size:
        np.testing.assert_allclose(L[good], np.linalg.cholesky(P[good]), atol=1e-13 * np.abs(P).max())


@pytest.mark.parametrize("method", ["lapack", "vectorized"])
def test_eigh_methods(method):
    rng = np.random.default_rng(3)
    P = _spd(rng, 7, 3)
    w, V = linalg.eigh(P, method)
    np.testing.assert_allclose((V * w[:, None, :]) @ V.swapaxes(-1, -2), P, atol=1e-14 * np.abs(P).max())


def test_sym_pinv_matches_numpy():
    rng = np.random.default_rng(4)
    S = _spd(rng, 6, 2)
    S[0] = [[1.0, 1.0], [1.0, 1.0]]  # singular
    for method in ("lapack", "vectorized"):
        np.testing.assert_allclose(linalg.sym_pinv(S, method), np.linalg.pinv(S, hermitian=True), rtol=1e-10,
                                   atol=1e-12)
    s1 = np.array([[[2.0]], [[0.0]]])
    np.testing.assert_array_equal(linalg.sym_pinv(s1), [[[0.5]], [[0.0]]])


def test_svd_sqrt_is_absolute_value_for_indefinite():
    P = np.array([[[2.0, 0.0], [0.0, -3.0]]])
    A, s = linalg.svd_sqrt(P)
    np.testing.assert_allclose(A @ A.swapaxes(-1, -2), [[[2.0, 0.0], [0.0, 3.0]]], atol=1e-15)
    np.testing.assert_allclose(np.sort(s[0]), [2.0, 3.0])


# ------------------------------------------------------------------ property test: SVD sigma points

_eig = st.one_of(
    st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, 1e-300, -1e-300, 1e-18, -1e-18, 1e-12]),
)


@st.composite
def symmetric_matrices(draw):
    n = draw(st.integers(1, 5))
    B = draw(st.sampled_from([1, 3, 130]))  # 130: the vectorised Jacobi kernel
    w = np.array(draw(st.lists(_eig, min_size=n, max_size=n)))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    Qm, _ = np.linalg.qr(rng.normal(size=(B, n, n)))
    scales = rng.uniform(0.5, 2.0, size=(B, 1))
    P = (Qm * (w * scales)[:, None, :]) @ Qm.swapaxes(-1, -2)
    P = 0.5 * (P + P.swapaxes(-1, -2))
    return P, w * scales


@settings(max_examples=60, deadline=None)
@given(symmetric_matrices())
def test_svd_sigma_points_never_fail_and_reproduce_P(case):
    P, w = case
    B, n = P.shape[0], P.shape[-1]
    wt = merwe_weights(n, alpha=1.0, beta=1.0, kappa=0.0)
    x = np.zeros((B, n))
    A, s = linalg.svd_sqrt(P)  # must not raise
    X = sigma_points(x, A, wt.scale)
    assert np.all(np.isfinite(X))
    D = X - x[:, None, :]
    carried = (D.swapaxes(-1, -2) * wt.Wc) @ D
    absP = (linalg.eigh(P)[1] * np.abs(linalg.eigh(P)[0])[:, None, :]) @ linalg.eigh(P)[1].swapaxes(-1, -2)
    tol = 1e-12 * max(np.abs(P).max(), 1e-300)
    assert np.abs(carried - absP).max() <= tol  # |P| always
    if np.all(w > 0):
        assert np.abs(carried - P).max() <= tol  # exactly P when positive definite


@settings(max_examples=40, deadline=None)
@given(symmetric_matrices(), st.sampled_from(["paper", "yang"]))
def test_svd_filter_never_raises_on_indefinite_or_singular_P(case, timing):
    from needle_gym.filters import make_filter

    P, _ = case
    B, n = P.shape[0], P.shape[-1]
    d = np.diagonal(P, axis1=1, axis2=2)
    P = P + np.eye(n) * np.maximum(0.0, -d.min(axis=1))[:, None, None]  # diagonal >= 0 (variances), often indefinite
    P = 0.5 * (P + P.swapaxes(-1, -2))

    def fx(X, u):
        return 0.9 * X

    def hx(X):
        return X[..., :1]

    x0 = np.zeros((B, n))
    f = make_filter("asvd-ukf", fx, hx, x0, np.eye(n), np.zeros((n, n)), np.array([[0.5]]), timing=timing)
    f.P = P.copy()  # indefinite or singular after construction (the constructor refuses an indefinite P0)
    for _ in range(3):
        f.step(np.ones(B), None)
    assert np.all(np.isfinite(f.x)) and np.all(np.isfinite(f.P)) and not f.diverged.any()


# ------------------------------------------------------------------ Jacobi warm start and bookkeeping

def _check_eigh(P, w, V, tol=1e-14):
    scale = np.abs(P).max(axis=(1, 2))[:, None, None]
    assert np.all(np.abs((V * w[:, None, :]) @ V.swapaxes(-1, -2) - P) <= tol * scale)
    assert np.abs(V.swapaxes(-1, -2) @ V - np.eye(P.shape[-1])).max() < tol


@pytest.mark.parametrize("n", [2, 3, 4])
def test_jacobi_warm_start_from_a_nearby_basis(n):
    rng = np.random.default_rng(n)
    B = 200
    P = _spd(rng, B, n, cond=1e4)
    E = rng.normal(size=(B, n, n)) * 1e-3 * np.abs(P).max(axis=(1, 2))[:, None, None]
    P2 = P + E + E.swapaxes(-1, -2)  # a nearby matrix (like P- after P)
    _, V0 = linalg.jacobi_eigh(P)
    w, V = linalg.jacobi_eigh(P2, V0=V0)
    _check_eigh(P2, w, V)
    wc, _ = linalg.jacobi_eigh(P2)
    np.testing.assert_allclose(np.sort(w, axis=1), np.sort(wc, axis=1), rtol=0, atol=1e-14 * np.abs(P2).max())
    # deterministic: the same inputs give the same bits
    w2, V2 = linalg.jacobi_eigh(P2, V0=V0)
    np.testing.assert_array_equal(w, w2)
    np.testing.assert_array_equal(V, V2)
    # a far basis (identity, random orthogonal) still gives the decomposition, only more sweeps
    Q, _ = np.linalg.qr(rng.normal(size=(B, n, n)))
    for basis in (np.broadcast_to(np.eye(n), (B, n, n)), Q):
        _check_eigh(P2, *linalg.jacobi_eigh(P2, V0=basis))


def test_jacobi_reads_only_the_lower_triangle_and_leaves_P_alone():
    rng = np.random.default_rng(7)
    P = _spd(rng, 150, 3)
    Pu = P.copy()
    iu = np.triu_indices(3, 1)
    Pu[:, iu[0], iu[1]] = 1e6  # garbage above the diagonal
    keep = Pu.copy()
    _, V0 = linalg.jacobi_eigh(P)
    for basis in (None, V0):
        w, V = linalg.jacobi_eigh(Pu, V0=basis)
        _check_eigh(P, w, V)
    np.testing.assert_array_equal(Pu, keep)


def test_svd_sqrt_jacobi_marks_non_finite_rows():
    rng = np.random.default_rng(8)
    P = _spd(rng, 140, 3)
    P[3, 1, 1] = np.nan
    P[5, 2, 2] = np.inf
    A, bad, V = linalg.svd_sqrt_jacobi(P)
    assert list(np.flatnonzero(bad)) == [3, 5]
    assert np.all(A[[3, 5]] == 0.0) and np.all(V[[3, 5]] == np.eye(3))
    ok = np.setdiff1d(np.arange(140), [3, 5])
    np.testing.assert_allclose(A[ok] @ A[ok].swapaxes(-1, -2), P[ok], rtol=0, atol=1e-14 * np.abs(P[ok]).max())


@pytest.mark.parametrize("scale", [1e-300, 1e-230, 1e-160, 1.0, 1e150, 1e200])
def test_jacobi_at_extreme_scales(scale):
    """The stopping rule squares entries: rows whose ||P||^2 would under- or overflow are scaled by 2^k."""
    rng = np.random.default_rng(9)
    P = _spd(rng, 140, 3, cond=1e3)
    M = rng.normal(size=(140, 3, 3))
    P[::2] = (M + M.swapaxes(-1, -2))[::2]  # indefinite rows too
    Ps = P * scale
    Ps[:3] = P[:3]  # a few rows of ordinary size in the same batch
    _, V0 = linalg.jacobi_eigh(Ps)
    for basis in (None, V0):
        w, V = linalg.jacobi_eigh(Ps, V0=basis)
        assert np.all(np.isfinite(w)) and np.all(np.isfinite(V))
        rec = (V * w[:, None, :]) @ V.swapaxes(-1, -2)
        assert np.all(np.abs(rec - Ps) <= 1e-14 * np.abs(Ps).max(axis=(1, 2))[:, None, None])
        assert np.abs(V.swapaxes(-1, -2) @ V - np.eye(3)).max() < 1e-14
