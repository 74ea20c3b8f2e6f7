"""The filters' model of the 3-D needle (needle_gym.target3d.estimation) is the plant's, and the filter on it is
consistent; the transverse ultrasound's frame has the 2-D sensor's statistics on each axis."""

import numpy as np

from needle_gym.controllers.aim_and_spin import AimAndSpin
from needle_gym.plant.curvature import Nominal
from needle_gym.plant.draws import BatchDraws
from needle_gym.plant.ultrasound import Ultrasound
from needle_gym.target3d.estimation import target3d_models
from needle_gym.target3d.scenarios import get_scenario3d
from needle_gym.target3d.sensor import TransverseUltrasound
from needle_gym.target3d.task import LAYOUT3D, Task3DConfig, advance
from needle_gym.target3d.vector import NeedleTarget3DVectorEnv


def test_filter_model_is_the_plant_with_nominal_or_state_curvature():
    rng = np.random.default_rng(0)
    B, k = 5, 13
    X = np.concatenate([rng.normal(0, 1, (B, k, 3)), rng.normal(0, 0.3, (B, k, 3)),
                        np.log(rng.uniform(1 / 300, 1 / 50, (B, k, 1)))], axis=2)
    u = np.stack([rng.uniform(-3, 3, B), rng.uniform(0, 1, B)], axis=1)[:, None, :]
    for aug in (False, True):
        kappa = np.exp(X[..., 6]) if aug else 1 / 122.0
        cfg = Task3DConfig(get_scenario3d("open").with_(curvature=Nominal(), kappa=1 / 122.0), substeps=2)
        fx, hx = target3d_models(cfg.dt, 1 / 122.0, 2, aug)
        out = fx(X if aug else X[..., :6], u)
        d = BatchDraws([np.random.default_rng(i) for i in range(B * k)], LAYOUT3D).step()
        flat = tuple(X[..., i].reshape(-1) for i in range(6))
        if aug:  # the plant at each point's own curvature: scale the nominal
            cfg = Task3DConfig(cfg.scenario.with_(kappa=1.0), substeps=2)
        q, *_ = advance(cfg, flat, np.zeros(B * k), np.zeros(B * k), np.zeros(B * k),
                        np.repeat(u[:, 0, 0], k), np.repeat(u[:, 0, 1], k) if not aug else
                        1 - (1 - np.repeat(u[:, 0, 1], k)) * np.reshape(kappa, -1), d)
        np.testing.assert_allclose(out[..., :6].reshape(-1, 6), np.stack(q, axis=1), rtol=1e-12, atol=1e-13)
        np.testing.assert_array_equal(hx(out), out[..., :2])
        if aug:
            np.testing.assert_array_equal(out[..., 6], X[..., 6])


def test_filter_on_the_full_pose_is_accurate_and_consistent():
    """60 runs of 'open' (validation seeds), the law fed the estimate: the tip's lateral error well under the
    ultrasound's sd (0.14 mm) and the NEES of the 6-state pose between 1.5 and 12 (n = 6; a filter told the wrong
    R, Q or model leaves the band)."""
    n = 60
    env = NeedleTarget3DVectorEnv(n, scenario="open", obs_mode="estimate", max_episode_steps=250)
    _, info = env.reset(seed=5100)
    law, k = AimAndSpin(), env.config.scenario.kappa
    nees, err = [], []
    for t in range(250):
        _, _, te, tr, info = env.step(law(info["estimate"], info["target"], k))
        e = info["estimate"] - info["state"]
        if t >= 50:
            nees.append(np.einsum("bi,bij,bj->b", e, np.linalg.inv(env.estimator.filter.P), e))
            err.append(np.abs(e[:, :2]))
    assert np.mean(err) < 0.04 and 1.5 < np.mean(nees) < 12, (np.mean(err), np.mean(nees))


def test_transverse_frame_statistics():
    us = Ultrasound(0.09, outlier_prob=0.1, outlier_magnitude=2.0, dropout_prob=0.2)
    sensor = TransverseUltrasound(us)
    n = 40000
    rng = np.random.default_rng(0)
    lay = LAYOUT3D
    d = lay.Step(*rng.standard_normal((lay.step_normals, n)), *rng.random((lay.step_uniforms, n)))
    q = (np.full(n, 1.0), np.full(n, -2.0), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n))
    y, var = sensor.measure(np.zeros(n), q, 0.1, d)
    dropped = np.isnan(y)
    np.testing.assert_array_equal(dropped, np.stack([d.dropout < 0.2] * 2, axis=1))  # a frame is dropped whole
    e = y - [1.0, -2.0]
    out = (d.outlier < 0.1) & ~dropped[:, 0]  # one outlier event per frame: both axes off by about 2 mm
    assert np.all(np.abs(e[out]) > 0.5) and np.all(np.abs(e[~out & ~dropped[:, 0]]) < 1.5)
    signs = np.sign(e[out])
    assert 0.45 < np.mean(signs[:, 0] == signs[:, 1]) < 0.55  # each axis its own outlier sign
    clean = e[~out & ~dropped[:, 0]]
    assert np.allclose(clean.var(axis=0), 0.09, rtol=0.03) and abs(np.corrcoef(clean.T)[0, 1]) < 0.02
    np.testing.assert_array_equal(sensor.R, 0.09 * np.eye(2))
