"""The Sage-Husa step (eqs. 38-40 corrected): its float path equals its array path and the written-out
formula under both guards; an unknown guard is refused; a bad row leaves the others as they were."""

import numpy as np
import pytest

# (resid, Pzz, R, d): an ordinary residual; a negative bracket (e^2 < Pzz); a jump above the clamp's upper bound;
# a collapse below its lower bound
_SH_CASES = [(0.3, 0.05, 0.02, 0.1), (0.01, 0.05, 0.02, 0.1), (5.0, 0.05, 0.02, 0.5), (0.0, 0.5, 1e-4, 0.9)]


@pytest.mark.parametrize("guard", ["clamp", "fallback"])
@pytest.mark.parametrize("case", _SH_CASES)
def test_the_float_path_of_sage_husa_equals_the_array_path_and_the_formula(guard, case):
    """One filter with a scalar measurement runs sage_husa_update on Python floats: the same numbers as on
    (1, 1, 1) arrays, and both as written out (eqs. 38-41 with the guard and the clamp)."""
    from needle_gym.filters.sage_husa import sage_husa_update

    resid, Pzz, R, d = case
    lo, hi = 2e-4, 2.0
    Rf, _, ef = sage_husa_update(R, None, resid, Pzz, d, guard=guard, R_lo=lo, R_hi=hi)
    Ra, _, ea = sage_husa_update(np.full((1, 1, 1), R), None, np.full((1, 1), resid), np.full((1, 1, 1), Pzz),
                                 np.full(1, d), guard=guard, R_lo=np.full((1, 1, 1), lo), R_hi=np.full((1, 1, 1), hi))
    bracket = resid * resid - Pzz
    step = 0.0 if (guard == "fallback" and bracket < 0) else d * bracket
    ref = max((1 - d) * R + step, lo)
    ref = min(ref, hi) if guard == "clamp" else ref
    assert type(Rf) is float and Rf == pytest.approx(ref, rel=1e-12) and Ra[0, 0, 0] == pytest.approx(ref, rel=1e-12)
    assert ef == ea[0, 0] == resid


def test_sage_husa_refuses_an_unknown_guard_and_keeps_good_rows_beside_a_bad_one():
    from needle_gym.filters.sage_husa import sage_husa_update

    with pytest.raises(ValueError, match="guard must be one of"):
        sage_husa_update(0.02, None, 0.1, 0.05, 0.1, guard="none", R_lo=1e-4, R_hi=1.0)
    rng = np.random.default_rng(2)
    R = np.stack([np.eye(2) * 0.02] * 3)
    resid = rng.normal(size=(3, 2)) * 0.3
    Pzz = np.stack([np.eye(2) * 0.01] * 3)
    kw = dict(guard="clamp", R_lo=None, R_hi=None, R_lo_eig=np.full(3, 1e-4), R_hi_eig=np.full(3, 1.0))
    good, _, _ = sage_husa_update(R, None, resid, Pzz, np.full(3, 0.2), **kw)
    resid[1] = np.inf
    mixed, _, _ = sage_husa_update(R, None, resid, Pzz, np.full(3, 0.2), **kw)
    np.testing.assert_allclose(mixed[[0, 2]], good[[0, 2]], rtol=1e-12)
    assert np.isnan(mixed[1]).all()
