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
    with pytest.raises(ValueError, match="kappa_frac"):
        TargetMPC(kappa_frac=True)
    assert TargetMPC(n_moves=np.int64(6)).n_moves == 6  # a NumPy integer is an integer


def test_the_arc_planner_names_a_bad_count_and_takes_numpy_integers():
    from needle_gym.controllers.aim_and_spin import ArcPlanner

    for bad in (0, 2.0, True, np.int64(0)):
        with pytest.raises(ValueError, match="angles must be an integer"):
            ArcPlanner(angles=bad)
    assert ArcPlanner(angles=np.int64(8), replan_every=np.int32(5)).angles == 8


def test_warm_multipliers_save_iterations_and_reach_the_same_optimum():
    """A replan two moves on from a solved plan: started from the shifted primal-dual solution (IPOPT's warm start) it
    takes fewer iterations than from the primal plan alone and reaches the same optimum as a cold solve."""
    env = NeedleTarget3DVectorEnv(1, scenario="obstacles", obs_mode="state")
    _, info = env.reset(seed=7)
    mpc = TargetMPC()
    kmax = mpc.kappa_frac * env.config.scenario.kappa
    pose, g, obs = info["state"][0], info["target"][0], info["obstacles"][0]
    W, S, ok, _ = mpc.solve(pose, g, obs, kmax)
    lam = mpc.last_multipliers
    assert ok and lam is not None
    q = mpc._rollout(pose[:5], W, S)[2 * mpc.substeps]  # the plan's state 7 steps (2 1/3 of its 12 moves) on
    nxt = np.concatenate([q, [pose[5]]])
    used = int(np.linalg.norm(q[:3] - pose[:3]) // (S / mpc.n_moves))
    assert used == 2  # two whole moves behind: the plan and its multipliers shifted by two
    warm = (np.concatenate([W[:, used:], np.repeat(W[:, -1:], used, axis=1)], axis=1),
            S - np.linalg.norm(q[:3] - pose[:3]))
    W1, S1, ok1, it_primal = mpc.solve(nxt, g, obs, kmax, warm)
    f_primal = mpc._solve(nxt, g, obs, kmax, (W1, S1), cost=True)[4]
    W2, S2, ok2, it_dual = mpc.solve(nxt, g, obs, kmax, warm, mpc.shift(*lam, used))
    f_dual = mpc._solve(nxt, g, obs, kmax, (W2, S2), cost=True)[4]
    W3, S3, ok3, _ = mpc.solve(nxt, g, obs, kmax)
    f_cold = mpc._solve(nxt, g, obs, kmax, (W3, S3), cost=True)[4]
    assert ok1 and ok2 and ok3
    assert it_dual < it_primal
    assert abs(f_dual - f_cold) <= 1e-6 * abs(f_cold) + 1e-9
    assert abs(f_primal - f_cold) <= 1e-6 * abs(f_cold) + 1e-9


def test_shift_moves_the_multipliers_by_whole_moves():
    mpc = TargetMPC(n_moves=3, substeps=2, max_obstacles=2)
    N, M, K = 3, 6, 2
    lx = np.arange(1 + 2 * N + 5 * M + K, dtype=float)
    lg = np.arange(5 * M + M * K + N, dtype=float) + 1000
    sx, sg = mpc.shift(lx, lg, 1)
    W = lx[1:1 + 2 * N].reshape(N, 2)
    assert np.array_equal(sx[1:1 + 2 * N].reshape(N, 2), np.vstack([W[1:], W[-1:]]))
    X = lx[1 + 2 * N:1 + 2 * N + 5 * M].reshape(M, 5)
    assert np.array_equal(sx[1 + 2 * N:1 + 2 * N + 5 * M].reshape(M, 5), np.vstack([X[2:], X[-1:], X[-1:]]))
    assert sx[0] == lx[0] and np.array_equal(sx[-K:], lx[-K:])
    kb = lg[5 * M + M * K:]
    assert np.array_equal(sg[5 * M + M * K:], np.r_[kb[1:], kb[-1]])
    ob = lg[5 * M:5 * M + M * K].reshape(M, K)
    assert np.array_equal(sg[5 * M:5 * M + M * K].reshape(M, K), np.vstack([ob[2:], ob[-1:], ob[-1:]]))
    gaps = lg[:5 * M].reshape(M, 5)
    assert np.array_equal(sg[:5 * M].reshape(M, 5), np.vstack([gaps[2:], gaps[-1:], gaps[-1:]]))
    assert np.array_equal(mpc.shift(lx, lg, 0)[0], lx)


def test_a_row_whose_target_moved_is_a_new_episode_solved_cold():
    """A vector env's autoreset gives a row a new target between two replans: the MPC forgets that row's plan and
    solves from scratch at once (the same action as a fresh MPC), while the other row keeps its held plan."""
    env = NeedleTarget3DVectorEnv(2, scenario="obstacles", obs_mode="state")
    _, info = env.reset(seed=11)
    _, other = NeedleTarget3DVectorEnv(1, scenario="obstacles", obs_mode="state").reset(seed=40)
    k = env.config.scenario.kappa
    pose, g, obs = info["state"], info["target"].copy(), info["obstacles"].copy()
    mpc = TargetMPC(dt=env.config.dt)
    first = mpc(pose, g, obs, k)
    held = mpc(pose, g, obs, k)  # age 1 < replan_every: both rows follow their plans, no solve
    np.testing.assert_array_equal(held, first)
    g[1], obs[1] = other["target"][0], other["obstacles"][0]
    moved = mpc(pose, g, obs, k)
    fresh = TargetMPC(dt=env.config.dt)(pose[1:], g[1:], obs[1:], k)
    np.testing.assert_allclose(moved[1], fresh[0], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(moved[0], held[0])
    assert mpc.last_solve["iterations"] and len(mpc.last_solve["iterations"]) == 1
