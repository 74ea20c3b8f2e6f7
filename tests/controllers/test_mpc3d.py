"""The 3-D MPC (needle_gym.controllers.mpc3d): its plans, integrated independently, reach the target past the
obstacles within the curvature bound."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from needle_gym.controllers.mpc3d import TargetMPC  # noqa: E402
from needle_gym.target3d.vector import NeedleTarget3DVectorEnv  # noqa: E402


def _integrate(q0, W, S):
    """Eq. 6 in arc length (x, y, z, alpha, beta) with the plan's piecewise-constant curvature vector, by solve_ivp
    move after move; the tip positions along the way."""
    q, pts = np.array(q0, dtype=float), []
    N = W.shape[1]
    for j in range(N):
        w = W[:, j]

        def f(s, y, w=w):
            return [np.sin(y[4]), -np.cos(y[4]) * np.sin(y[3]), np.cos(y[4]) * np.cos(y[3]), w[0] / np.cos(y[4]), w[1]]

        sol = solve_ivp(f, (0, S / N), q, rtol=1e-10, atol=1e-12, dense_output=True)
        pts.append(sol.sol(np.linspace(0, S / N, 30)).T[:, :3])
        q = sol.y[:, -1]
    return q, np.concatenate(pts)


def test_plans_reach_the_target_clear_of_the_obstacles():
    env = NeedleTarget3DVectorEnv(3, scenario="obstacles", obs_mode="state")
    _, info = env.reset(seed=3)
    mpc = TargetMPC()
    kmax = mpc.kappa_frac * env.config.scenario.kappa
    for i in range(3):
        pose, g, obs = info["state"][i], info["target"][i], info["obstacles"][i]
        W, S, ok, _ = mpc.solve(pose, g, obs, kmax)
        assert ok and np.all(np.hypot(*W) <= kmax * (1 + 1e-6))
        q, pts = _integrate(pose[:5], W, S)
        assert np.linalg.norm(q[:3] - g) < 0.05  # the midpoint steps' error over ~100 mm, then the terminal cost's
        d = np.linalg.norm(pts[:, None] - obs[None, :, :3], axis=2) - obs[None, :, 3]
        assert d.min() > mpc.margin - 0.15  # between its nodes (2.5-3 mm apart) the plan may cut its margin a bit


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="n_moves"):
        TargetMPC(n_moves=0)
    with pytest.raises(ValueError, match="kappa_frac"):
        TargetMPC(kappa_frac=1.5)
