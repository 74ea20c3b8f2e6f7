"""The 3-D plant (needle_gym.target3d.task): eq. 6 with duty cycling against solve_ivp, the duty-cycling model
against explicit spinning, the 2-D plant in the limit of no spinning, the task's geometry and its score."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from needle_gym.plant.backend import NUMPY
from needle_gym.plant.draws import BatchDraws
from needle_gym.plant.kinematics import full_rates
from needle_gym.plant.step import PlantConfig
from needle_gym.plant.step import advance as advance2d
from needle_gym.target3d.scenarios import get_scenario3d
from needle_gym.target3d.task import LAYOUT3D, Task3DConfig, advance, draw_task, score, segment_sphere_hit

K = 1 / 122.0


def _eq6(t, q, kappa, u):
    return full_rates(q, kappa, u)


def _draws(n, seed=0):
    return BatchDraws([np.random.default_rng(seed + i) for i in range(n)], LAYOUT3D)


def _plant_vs_solve_ivp(substeps):
    cfg = Task3DConfig("open", dt=0.1, substeps=substeps)
    rng = np.random.default_rng(0)
    q = tuple(np.array([v]) for v in (0.3, -0.2, 0.0, 0.05, -0.04, 0.3))
    ref = np.array([c[0] for c in q])
    d = _draws(1)
    cs = np.zeros(1)
    for k in range(150):
        u, duty = rng.uniform(-3, 3, 1), rng.uniform(0, 1, 1)
        q, cs, kappa, _, _ = advance(cfg, q, cs, np.zeros(1), np.full(1, 0.1 * k), u, duty, d.step())
        ref = solve_ivp(_eq6, (0, 0.1), ref, args=((1 - duty[0]) * kappa[0], u[0]), rtol=1e-12, atol=1e-12,
                        method="DOP853").y[:, -1]
    return np.abs(np.array([c[0] for c in q]) - ref).max()


def test_plant_matches_solve_ivp_of_eq6_with_duty_cycling():
    """150 periods of random rotation rates (up to 3 rad/s) and duty cycles: RK4's error, and its fourth order
    (4 substeps: 4^4 = 256 times smaller, at least 100 here)."""
    e1, e4 = _plant_vs_solve_ivp(1), _plant_vs_solve_ivp(4)
    assert e1 < 1e-6 and e4 < e1 / 100, (e1, e4)


def _spinning_path(kappa, duty, T, dt, micro):
    """Eq. 6 integrated with the spins written out: each of ``micro`` parts of a period spins one full turn in a
    fraction ``duty`` of it, then inserts without rotation."""
    q = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.7])
    tau = dt / micro
    for _ in range(int(round(T / dt)) * micro):
        if duty > 0:
            q = solve_ivp(_eq6, (0, duty * tau), q, args=(kappa, 2 * math.pi / (duty * tau)), rtol=1e-10,
                          atol=1e-12).y[:, -1]
        q = solve_ivp(_eq6, (0, (1 - duty) * tau), q, args=(kappa, 0.0), rtol=1e-10, atol=1e-12).y[:, -1]
    return q


def test_duty_cycling_model_is_the_limit_of_fast_spinning():
    """The averaged model (curvature (1 - d) k) against spins written out: the gap shrinks as the spins get
    shorter, toward 0 (Minhas et al. 2007's linear law as the limit)."""
    kappa, duty, T, dt = 1 / 60.0, 0.4, 8.0, 0.2
    avg = solve_ivp(_eq6, (0, T), [0, 0, 0, 0, 0, 0.7], args=((1 - duty) * kappa, 0.0), rtol=1e-11,
                    atol=1e-12).y[:3, -1]
    gaps = [np.linalg.norm(_spinning_path(kappa, duty, T, dt, m)[:3] - avg) for m in (1, 4)]
    straight = np.linalg.norm(avg - [0, 0, T])
    assert gaps[1] < 0.35 * gaps[0], gaps
    assert gaps[1] < 0.02 * straight, (gaps, straight)


def test_no_spinning_equals_the_2d_plant():
    """duty = 0: the 3-D plant is the 2-D env's plant (same curvature model, kinematics and steps)."""
    cfg3 = Task3DConfig(get_scenario3d("open"), dt=0.05)
    cfg2 = PlantConfig("paper-table3", dt=0.05)  # curvature ConstantOffset(5 %), as the 3-D 'open'
    assert cfg2.scenario.curvature == cfg3.scenario.curvature and cfg2.scenario.kappa == cfg3.scenario.kappa
    rng = np.random.default_rng(1)
    n = 4
    q3 = q2 = tuple(rng.normal(0, 0.1, n) for _ in range(6))
    cs = rng.uniform(-0.05, 0.05, n)
    d3 = _draws(n)
    from needle_gym.plant.draws import StepDraws
    for k in range(40):
        u = rng.uniform(-0.5, 0.5, n)
        s3 = d3.step()
        q3, cs3, k3, _, _ = advance(cfg3, q3, cs, np.zeros(n), np.full(n, 0.05 * k), u, np.zeros(n), s3)
        s2 = StepDraws(**{f: getattr(s3, f) if f in s3._fields else np.full(n, 0.5) for f in StepDraws._fields})
        q2, cs2, k2, _, _ = advance2d(cfg2, q2, cs, np.zeros(n), np.full(n, 0.05 * k), u, s2, NUMPY)
        np.testing.assert_array_equal(np.stack(q3), np.stack(q2))
        np.testing.assert_array_equal(k3, k2)
        cs = cs3


def test_task_geometry_blocks_the_straight_path():
    sc = get_scenario3d("obstacles")
    d = _draws(300, seed=5).episode(np.arange(300))
    g, obs = draw_task(sc, d)
    assert np.all((g[:, 2] >= 90) & (g[:, 2] <= 120))
    R = 1 / sc.kappa
    reach = R - np.sqrt(R * R - g[:, 2] ** 2)
    assert np.all(np.hypot(g[:, 0], g[:, 1]) <= np.minimum(sc.target_lateral * reach, sc.target_lateral_max) + 1e-12)
    c1, r1, c2, r2 = obs[:, 0, :3], obs[:, 0, 3], obs[:, 1, :3], obs[:, 1, 3]
    u = g / np.linalg.norm(g, axis=1, keepdims=True)
    off = np.linalg.norm(c1 - np.sum(c1 * u, 1)[:, None] * u, axis=1)  # distance of obstacle 1 from the chord
    assert np.all(off <= sc.obstacle_offset * r1 + 1e-12)
    np.testing.assert_allclose(np.linalg.norm(c2 - c1, axis=1), r1 + r2, rtol=1e-12)  # touching
    frac = np.sum(c1 * u, 1) / np.linalg.norm(g, axis=1)
    assert np.all((frac >= 0.4 - 1e-12) & (frac <= 0.6 + 1e-12))
    assert segment_sphere_hit(np.zeros_like(g), g, obs).all()  # the straight chord to the target always hits


def test_segment_sphere_hit_against_dense_sampling():
    rng = np.random.default_rng(2)
    n = 300
    p0, p1 = rng.normal(0, 3, (n, 3)), rng.normal(0, 3, (n, 3))
    spheres = np.concatenate([rng.normal(0, 2, (n, 2, 3)), rng.uniform(0.5, 2.5, (n, 2, 1))], axis=2)
    spheres[::3, 1, 3] = 0.0  # unused slots never hit
    s = np.linspace(0, 1, 2001)
    pts = p0[:, None] + s[None, :, None] * (p1 - p0)[:, None]
    d = np.linalg.norm(pts[:, :, None] - spheres[:, None, :, :3], axis=3).min(axis=1)
    brute = np.any((spheres[:, :, 3] > 0) & (d < spheres[:, :, 3]), axis=1)
    near = np.any(np.abs(d - spheres[:, :, 3]) < 1e-2, axis=1)  # grazing: the sampling's resolution
    got = segment_sphere_hit(p0, p1, spheres)
    assert np.array_equal(got[~near], brute[~near]) and 0.1 < brute.mean() < 0.9


def test_score_crossing_error_success_and_failures():
    cfg = Task3DConfig("open")
    target = np.array([[1.0, 0.0, 10.0]] * 4)
    obstacles = np.zeros((4, 2, 4))
    obstacles[3, 0] = [0.0, 0.0, 5.0, 1.0]
    z = np.zeros(4)
    q0 = (z, z, np.array([9.95, 9.95, 5.0, 4.5]), z, z, z)
    # row 0: crosses z = 10 half way through a step from x = 0 to x = 2 (crossing at x = 1: error 0); row 1: from
    # (0, 0) to (0, 4) (crossing at y = 2: error |(-1, 2)| = sqrt 5); row 2: leaves laterally; row 3: hits
    q1 = (np.array([2.0, 0.0, 41.0, 0.0]), np.array([0.0, 4.0, 0.0, 0.0]), np.array([10.05, 10.05, 5.1, 5.5]), z,
          z, z)
    reward, term, reached, success, hit, out, err = score(cfg, q0, q1, np.zeros(4), target, obstacles)
    np.testing.assert_allclose(err[:2], [0.0, math.sqrt(5.0)], atol=1e-12)
    assert list(reached) == [True, True, False, False] and list(success) == [True, False, False, False]
    assert list(out) == [False, False, True, False] and list(hit) == [False, False, False, True]
    assert term.all() and reward[2] == reward[3] == -cfg.failure_penalty
    d0, d1 = np.linalg.norm([1, 0, 0.05]), np.linalg.norm([1, 0, 0.05])
    assert reward[0] == pytest.approx(d0 - d1 + cfg.success_bonus)
