"""The VB measurement noise row by row: a skipped row leaks nothing into the others, a down-weighted frame
is updated with the VB noise over its weight, a row that fails after the VB step gets its statistics back."""

import numpy as np
import pytest


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
def test_a_skipped_row_away_from_the_prior_leaks_nothing_into_the_others(kind):
    """VB statistics moved away from the stationary prior (100 frames), then row 1 has no frame for 20 steps: the
    batch's other rows equal filters run alone on their own frames, and row 1's statistics do not move."""
    from robust_cases import build, kind_opts, linear_model, simulate

    F, H, Q, R, fx, hx = linear_model()
    B, T = 3, 120
    _, ys = simulate(F, H, Q, R * 4.0, B, T, seed=21)  # the true R is 4x the told one: VB moves
    ys[100:, 1] = np.nan
    opts = dict(noise="vb", **kind_opts(kind))
    f = build(kind, fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, **opts)
    alone = [build(kind, fx, hx, np.zeros((1, 2)), np.eye(2), Q, R, **opts) for _ in range(B)]
    for t in range(T):
        if t == 100:
            a1, b1 = f.robust.alpha[1].copy(), f.robust.beta[1].copy()
            assert not np.allclose(f.R[1], R)  # away from the prior
        f.step(ys[t])
        for i in range(B):
            alone[i].step(ys[t, i:i + 1])
    for i in (0, 2):
        np.testing.assert_allclose(f.x[i], alone[i].x[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(f.P[i], alone[i].P[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(f.R[i], alone[i].R[0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(f.robust.alpha[1], a1)
    np.testing.assert_array_equal(f.robust.beta[1], b1)


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
def test_a_down_weighted_frame_is_updated_with_the_vb_noise_over_its_weight(kind):
    """With Huber weights and VB noise together (the robust-ukf preset), the frame's innovation covariance is
    ``P_zz + R_hat / w`` (needle_gym.filters.robust): P_zz of the linear model is H P- H^T, exact for both filters."""
    from robust_cases import build, linear_model

    F, H, Q, R, fx, hx = linear_model()
    f = build(kind, fx, hx, np.zeros((2, 2)), np.eye(2), Q, R, weighting="huber", huber_k=1.0, noise="vb")
    f.predict()
    P_prior = f.P.copy()
    f.update(np.array([[8.0], [0.1]]))  # row 0: a large residual (w < 1); row 1: an ordinary one
    d = f.diagnostics
    assert d.weight[0] < 0.5 and d.weight[1] == 1.0
    Pzz = np.einsum("ij,bjk,lk->bil", H, P_prior, H)
    np.testing.assert_allclose(d.S, Pzz + f.R / d.weight[:, None, None], rtol=1e-10)


def test_a_row_that_fails_after_the_vb_step_gets_its_vb_statistics_back():
    from robust_cases import build, linear_model

    F, H, Q, R, fx, hx = linear_model()
    f = build("ukf", fx, hx, np.zeros((2, 2)), np.eye(2), Q, R, noise="vb", on_failure="mark")
    for _ in range(5):
        f.step(np.array([[0.1], [0.2]]))
    a, b = f.robust.alpha.copy(), f.robust.beta.copy()
    with np.errstate(over="ignore", invalid="ignore"):
        f.step(np.array([[0.1], [1e300]]))  # row 1: its update overflows after the VB step
    assert f.diverged.tolist() == [False, True]
    np.testing.assert_array_equal(f.robust.alpha[1], a[1])
    np.testing.assert_array_equal(f.robust.beta[1], b[1])
    assert not np.array_equal(f.robust.beta[0], b[0])
