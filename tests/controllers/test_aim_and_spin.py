"""The aim-and-spin law and the arc planner (needle_gym.controllers.aim_and_spin) on the 3-D plant."""

import numpy as np
import pytest

from needle_gym.controllers.aim_and_spin import AimAndSpin, ArcPlanner
from needle_gym.controllers.arcs import arc_points, arc_to, polyline_clear, tip_frame
from needle_gym.target3d.task import segment_sphere_hit
from needle_gym.target3d.vector import NeedleTarget3DVectorEnv


def _run(scenario, n, planner=None, seed=0, law=None):
    env = NeedleTarget3DVectorEnv(n, scenario=scenario, obs_mode="state")
    _, info = env.reset(seed=seed)
    law = law or AimAndSpin()
    k = env.config.scenario.kappa
    done = np.zeros(n, dtype=bool)
    out = {key: np.zeros(n) for key in ("success", "obstacle_hit", "targeting_error")}
    while not done.all():
        aim = info["target"] if planner is None else planner(info["state"], info["target"], info["obstacles"], k)
        _, _, te, tr, info = env.step(law(info["state"], aim, k))
        fin = (te | tr) & ~done
        for key in out:
            out[key][fin] = info[key][fin]
        done |= te | tr
    return out


def test_on_the_true_state_the_law_reaches_every_target_exactly():
    """Curvature +/-5 % unknown to the law: the arc it steers is refitted every period, so the tip crosses the
    target's depth at its centre (a wrong sign in the bevel angle, the duty cycle or the drift term misses by mm)."""
    out = _run("open", 12)
    assert out["success"].all() and out["targeting_error"].max() < 1e-4


def test_the_obstacle_blind_law_hits_and_the_planner_does_not():
    blind = _run("obstacles", 10, seed=40)
    planned = _run("obstacles", 10, planner=ArcPlanner(), seed=40)
    assert blind["obstacle_hit"].sum() >= 3
    assert planned["obstacle_hit"].sum() == 0 and planned["success"].all()


def test_clear_is_the_exact_polyline_check():
    rng = np.random.default_rng(4)
    n = 200
    pts = np.cumsum(rng.normal(0, 1, (n, 6, 3)), axis=1)
    obs = np.concatenate([rng.normal(0, 2, (n, 2, 3)), rng.uniform(0.5, 2, (n, 2, 1))], axis=2)
    hit = np.zeros(n, dtype=bool)
    for j in range(5):
        hit |= segment_sphere_hit(pts[:, j], pts[:, j + 1], obs + [0, 0, 0, 0.25])
    assert np.array_equal(polyline_clear(pts, obs, 0.25), ~hit) and 0.2 < hit.mean() < 0.9


def test_planned_arcs_keep_their_margin():
    """Every plan the planner finds from the entry: its two arcs, sampled 400 times each, keep ``margin`` less the
    chord's bulge (0.05 mm) from every obstacle, and need at most ``kappa_frac`` of the curvature."""
    env = NeedleTarget3DVectorEnv(64, scenario="obstacles", obs_mode="state")
    _, info = env.reset(seed=7)
    pl = ArcPlanner(replan_every=1)
    k = env.config.scenario.kappa
    pose, g, obs = info["state"], info["target"], info["obstacles"]
    aim = pl(pose, g, obs, k)
    via = np.flatnonzero(np.any(aim != g, axis=1))
    assert via.size > 40 and pl.unplanned == 0
    t, _, _ = tip_frame(pose[via, 3], pose[via, 4])
    k1, n1, l1, t1 = arc_to(pose[via, :3], t, aim[via])
    k2, n2, l2, _ = arc_to(aim[via], t1, g[via])
    s = np.linspace(0, 1, 400)[None]
    for p0, tt, nn, kk, ll in ((pose[via, :3], t, n1, k1, l1), (aim[via], t1, n2, k2, l2)):
        pts = arc_points(p0, tt, nn, kk, s * ll[:, None])
        d = np.linalg.norm(pts[:, :, None] - obs[via][:, None, :, :3], axis=3) - obs[via][:, None, :, 3]
        assert d.min() > pl.margin - 0.05
        assert np.all(kk <= pl.kappa_frac * k + 1e-12)


@pytest.mark.parametrize("kwargs", [dict(u_max=0.0), dict(k_gamma=float("nan")), dict(lookahead=-1.0),
                                    dict(gain=True)])
def test_bad_gains_are_named(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        AimAndSpin(**kwargs)


def test_an_aligned_bevel_is_held_against_eq6_drift():
    """With the bevel on the arc's plane (err = 0) the law's rotation rate cancels eq. 6's drift of gamma at the
    curvature it commands: d gamma / dt = 0 (u = k_eff cos(gamma) tan(beta))."""
    from needle_gym.controllers.arcs import bevel_angle
    from needle_gym.plant.kinematics import full_rates

    rng = np.random.default_rng(5)
    n = 20
    alpha, beta = rng.uniform(-0.4, 0.4, n), rng.uniform(-0.4, 0.4, n)
    p = rng.normal(0, 1, (n, 3))
    t, ea, eb = tip_frame(alpha, beta)
    aim = p + 60 * t + rng.normal(0, 4, (n, 3))
    law = AimAndSpin(lookahead=0.0, gain=1.0)
    _, nrm, _, _ = arc_to(p, t, aim)
    gamma = bevel_angle(nrm, ea, eb)
    k_hat = 1 / 122.0
    a = law(np.column_stack([p, alpha, beta, gamma]), aim, k_hat)
    k_eff = (1 - a[:, 1]) * k_hat
    assert np.all(a[:, 1] < 1)  # it curves
    dgamma = full_rates((0, 0, 0, alpha, beta, gamma), k_eff, a[:, 0] * law.u_max)[5]
    np.testing.assert_allclose(dgamma, 0.0, atol=1e-15)
    k_need = arc_to(p, t, aim)[0]
    np.testing.assert_allclose(k_eff, np.minimum(k_need, k_hat), rtol=1e-12)  # and steers the arc's curvature
