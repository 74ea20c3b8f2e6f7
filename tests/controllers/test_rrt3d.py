"""The RRT over duty-cycled arcs (needle_gym.controllers.rrt3d, rrt3d_tree): its paths checked by independent
code (a numerical integration of the arcs' Frenet equations and a dense distance check), its search where the
straight path hits, its reproducibility, its replanning in the loop and its argument checks."""

import numpy as np
import pytest

from needle_gym.controllers.aim_and_spin import AimAndSpin
from needle_gym.controllers.arcs import tip_frame
from needle_gym.controllers.rrt3d import RRTPlanner, episode_rng
from needle_gym.controllers.rrt3d_tree import grow_trees
from needle_gym.target3d.vector import NeedleTarget3DVectorEnv

K = 1 / 122.0
OPTS = dict(iterations=200, step=10.0, goal_bias=0.2, margin=0.5)


def _integrate(p, t, n, kappa, length, steps=400):
    """RK4 of the arc's Frenet equations ``p' = t, t' = kappa n, n' = -kappa t`` over ``length``: the points
    ``(steps + 1, 3)`` and the end heading (no use of the arcs module's closed forms)."""
    y = np.concatenate([p, t, n])
    f = lambda y: np.concatenate([y[3:6], kappa * y[6:9], -kappa * y[3:6]])  # noqa: E731
    h = length / steps
    pts = [y[:3].copy()]
    for _ in range(steps):
        k1 = f(y)
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        pts.append(y[:3].copy())
    return np.array(pts), y[3:6]


def _episodes(n, seed, scenario="obstacles"):
    env = NeedleTarget3DVectorEnv(n, scenario=scenario, obs_mode="state")
    _, info = env.reset(seed=seed)
    t, _, _ = tip_frame(info["state"][:, 3], info["state"][:, 4])
    return info["state"][:, :3], t, info["target"], info["obstacles"]


def _dense_hits(pts, obstacles):
    """Whether the dense points ``(S, 3)`` come within each sphere's radius (radius 0: no sphere), and the least
    clearance."""
    d = np.linalg.norm(pts[:, None, :] - obstacles[None, :, :3], axis=2) - obstacles[None, :, 3]
    d = d[:, obstacles[:, 3] > 0]
    return d.min()


def test_every_path_is_kinematically_feasible_and_clear():
    """From 32 starts on 'obstacles' (the chord to each target hits its obstacle): every path starts at the tip
    along its heading and ends at the target; each arc has curvature <= kmax, a normal orthogonal to the heading,
    and integrated numerically lands on the next point with the next heading (tangent-continuous joints); and
    the integrated path keeps the margin (less 0.01 mm) from every obstacle."""
    p, t, g, obs = _episodes(32, seed=11)
    kmax = np.full(32, 0.9 * K)
    rngs = [episode_rng(0, g[i], obs[i]) for i in range(32)]
    paths, _ = grow_trees(p, t, g, obs, kmax, rngs, **OPTS)
    found = [i for i, path in enumerate(paths) if path is not None]
    assert len(found) >= 30
    for i in range(32):  # the straight chord hits in every episode of the scenario: the search was needed
        chord = p[i] + np.linspace(0, 1, 2001)[:, None] * (g[i] - p[i])
        assert _dense_hits(chord, obs[i]) < 0
    for i in found:
        path = paths[i]
        np.testing.assert_allclose(path.points[0], p[i], atol=1e-12)
        np.testing.assert_allclose(path.headings[0], t[i], atol=1e-12)
        np.testing.assert_allclose(path.points[-1], g[i], atol=1e-9)
        assert np.all(path.kappa <= kmax[i] + 1e-12) and np.all(path.kappa >= 0) and np.all(path.length > 0)
        for j in range(len(path.kappa)):
            nrm = path.normal[j]
            assert abs(np.dot(nrm, path.headings[j])) < 1e-9 and abs(np.linalg.norm(nrm) - 1) < 1e-9
            pts, t_end = _integrate(path.points[j], path.headings[j], nrm, path.kappa[j], path.length[j])
            np.testing.assert_allclose(pts[-1], path.points[j + 1], atol=1e-7)
            np.testing.assert_allclose(t_end, path.headings[j + 1], atol=1e-9)
            assert _dense_hits(pts, obs[i]) > OPTS["margin"] - 0.01


def test_where_the_straight_path_hits_the_tree_goes_round():
    """A sphere of radius 2 mm 0.8 mm off the straight line to a target 80 mm deep: the straight insertion hits;
    the tree finds a path to the target's centre that keeps the margin, whatever the generator's seed. (On the
    line itself, an S-curve of curvature <= 0.9/122 mm^-1 leaves it by at most ~2.9 mm at 40 mm: no path.)"""
    p, t = np.zeros((8, 3)), np.tile([0.0, 0.0, 1.0], (8, 1))
    g = np.tile([0.0, 0.0, 80.0], (8, 1))
    obs = np.tile([[0.8, 0.0, 40.0, 2.0], [0.0, 0.0, 0.0, 0.0]], (8, 1, 1))
    paths, used = grow_trees(p, t, g, obs, np.full(8, 0.9 * K), [np.random.default_rng(s) for s in range(8)],
                             **OPTS)
    assert all(path is not None for path in paths) and np.all(used > 0)
    for path in paths:
        np.testing.assert_allclose(path.points[-1], g[0], atol=1e-9)
        dense = np.concatenate([_integrate(path.points[j], path.headings[j], path.normal[j], path.kappa[j],
                                           path.length[j])[0] for j in range(len(path.kappa))])
        assert _dense_hits(dense, obs[0]) > 0.49
        assert np.abs(dense[:, :2]).max() > 1.2  # it left the line by more than the sphere's reach of it


def test_a_target_outside_the_reachable_set_has_no_path_and_the_planner_falls_back():
    """10 mm off the heading's line at 40 mm needs curvature 2 h / (a^2 + h^2) = 1/85 mm^-1 > kmax: no tree finds
    a path (every arc of one within kmax); the planner counts the fallback and aims at the target directly."""
    p, t = np.zeros((3, 3)), np.tile([0.0, 0.0, 1.0], (3, 1))
    g = np.tile([10.0, 0.0, 40.0], (3, 1))
    obs = np.zeros((3, 2, 4))
    paths, used = grow_trees(p, t, g, obs, np.full(3, 0.9 * K), [np.random.default_rng(s) for s in range(3)],
                             **OPTS)
    assert paths == [None] * 3 and np.all(used == OPTS["iterations"])
    pl = RRTPlanner(iterations=50)
    aim = pl(np.zeros((3, 6)), g, obs, K)
    np.testing.assert_array_equal(aim, g)
    assert pl.fallbacks == pl.unplanned == 3 and pl.trees == 3


def test_without_a_path_past_a_blocking_obstacle_it_follows_a_clear_branch():
    """The unreachable target of the test above with a sphere on the direct arc to it: no path reaches the target
    (the branch to the node nearest it does, ``reaches=False``, feasible and clear by the integration); the planner
    counts the fallback and aims along that branch, not through the sphere."""
    from needle_gym.controllers.arcs import arc_points, arc_to

    p, t = np.zeros((2, 3)), np.tile([0.0, 0.0, 1.0], (2, 1))
    g = np.tile([10.0, 0.0, 40.0], (2, 1))
    k, n, length, _ = arc_to(p, t, g)
    mid = arc_points(p, t, n, k, 0.5 * length[:, None])[:, 0]
    obs = np.zeros((2, 2, 4))
    obs[:, 0, :3], obs[:, 0, 3] = mid, 1.0
    paths, _ = grow_trees(p, t, g, obs, np.full(2, 0.9 * K), [np.random.default_rng(s) for s in range(2)],
                          partial=True, **OPTS)
    for path in paths:
        assert path is not None and not path.reaches and np.all(path.kappa <= 0.9 * K + 1e-12)
        for j in range(len(path.kappa)):
            pts, t_end = _integrate(path.points[j], path.headings[j], path.normal[j], path.kappa[j], path.length[j])
            np.testing.assert_allclose(pts[-1], path.points[j + 1], atol=1e-7)
            assert _dense_hits(pts, obs[0]) > OPTS["margin"] - 0.01
    pl = RRTPlanner(iterations=50)
    aim = pl(np.zeros((2, 6)), g, obs, K)
    assert pl.fallbacks == 2 and not np.any(np.all(aim == g, axis=1))
    seg = np.linspace(0, 1, 200)[:, None]
    for i in range(2):  # the aim's arc from the tip keeps clear of the sphere
        ka, na, la, _ = arc_to(p[i:i + 1], t[i:i + 1], aim[i:i + 1])
        assert _dense_hits(arc_points(p[i:i + 1], t[i:i + 1], na, ka, seg.T * la)[0], obs[i]) > 0


def test_the_same_seed_gives_the_same_plan_whatever_the_batch():
    p, t, g, obs = _episodes(12, seed=3)
    kmax = np.full(12, 0.9 * K)
    a, _ = grow_trees(p, t, g, obs, kmax, [episode_rng(5, g[i], obs[i]) for i in range(12)], **OPTS)
    b, _ = grow_trees(p, t, g, obs, kmax, [episode_rng(5, g[i], obs[i]) for i in range(12)], **OPTS)
    alone, _ = grow_trees(p[4:5], t[4:5], g[4:5], obs[4:5], kmax[4:5], [episode_rng(5, g[4], obs[4])], **OPTS)
    other, _ = grow_trees(p, t, g, obs, kmax, [episode_rng(6, g[i], obs[i]) for i in range(12)], **OPTS)
    for x, y in zip(a, b):
        assert (x is None) == (y is None)
        if x is not None:
            assert np.array_equal(x.points, y.points) and np.array_equal(x.kappa, y.kappa)
    assert np.array_equal(alone[0].points, a[4].points)  # row 4's tree does not depend on the other rows
    assert any(x.points.shape != y.points.shape or not np.array_equal(x.points, y.points)
               for x, y in zip(a, other) if x is not None and y is not None)


def _closed_loop(n, seed, max_time=None):
    env = NeedleTarget3DVectorEnv(n, scenario="obstacles", obs_mode="state", max_time=max_time)
    _, info = env.reset(seed=seed)
    law, pl = AimAndSpin(), RRTPlanner()
    done = np.zeros(n, dtype=bool)
    success, hit, path = np.zeros(n, bool), np.zeros(n, bool), [info["state"]]
    while not done.all():
        aim = pl(info["state"], info["target"], info["obstacles"], K)
        _, _, te, tr, info = env.step(law(info["state"], aim, K))
        fin = (te | tr) & ~done
        success[fin], hit[fin] = info["success"][fin], info["obstacle_hit"][fin]
        done |= te | tr
        path.append(info["state"])
    return success, hit, pl, np.array(path)


def test_in_the_loop_it_replans_and_reaches_every_target_past_the_obstacles():
    """12 runs of 'obstacles' on the true pose: no hit, every target reached; the plans are re-fitted and kept
    most of the time (rapid replanning) and every episode grew a tree."""
    success, hit, pl, _ = _closed_loop(12, 40)
    assert success.all() and not hit.any()
    assert pl.trees >= 12 and pl.reused > 5 * pl.trees


def test_a_run_in_the_loop_is_the_same_in_any_batch_bit_for_bit():
    """Run 2 of a batch of 3 and the same seed alone, for 30 s: the same poses to the last bit (each episode's
    generator comes from its own target and obstacles)."""
    batch = _closed_loop(3, 40, max_time=30.0)[3]
    alone = _closed_loop(1, 42, max_time=30.0)[3]
    assert np.array_equal(batch[:, 2], alone[:, 0])


@pytest.mark.parametrize("kwargs", [dict(iterations=0), dict(iterations=2.5), dict(step=0.0),
                                    dict(goal_bias=1.5), dict(margin=float("nan")), dict(kappa_frac=0.0),
                                    dict(replan_every=True), dict(spacing=-1.0), dict(seed=-3),
                                    dict(reuse="yes")])
def test_bad_settings_are_named_with_their_value_and_range(kwargs):
    name, value = next(iter(kwargs.items()))
    with pytest.raises(ValueError, match=rf"{name} must be .*got {name}={value!r}"):
        RRTPlanner(**kwargs)


def test_bad_inputs_are_named():
    pl = RRTPlanner()
    pose, g, obs = np.zeros((2, 6)), np.tile([0, 0, 80.0], (2, 1)), np.zeros((2, 2, 4))
    with pytest.raises(ValueError, match=r"pose must be an array \(N, 6\).*shape \(2, 5\)"):
        pl(np.zeros((2, 5)), g, obs, K)
    with pytest.raises(ValueError, match=r"target must be an array \(2, 3\).*shape \(3,\)"):
        pl(pose, g[0], obs, K)
    with pytest.raises(ValueError, match=r"obstacles must be an array \(2, K, 4\)"):
        pl(pose, g, np.zeros((2, 3)), K)
    with pytest.raises(ValueError, match=r"kappa_hat must be a curvature > 0.*got -0.1"):
        pl(pose, g, obs, -0.1)
