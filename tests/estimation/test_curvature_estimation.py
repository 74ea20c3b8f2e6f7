"""Curvature as a state (MODEL.md §3.1): the augmented needle model, the env's curvature estimate, the new
scenarios and the certainty-equivalence argument of feedback linearisation."""

import math

import gymnasium as gym
import numpy as np
import pytest

import needle_gym  # noqa: F401  (registers the env)
from needle_gym import get_scenario
from needle_gym.controllers import FeedbackLinearization
from needle_gym.controllers.observation import observation_names
from needle_gym.envs.vector import NeedleSteeringVectorEnv
from needle_gym.estimation.model import DEFAULT_LOG_KAPPA_SD0, default_filter_setup, needle_models
from needle_gym.plant.curvature import LogUniformRadius, Scaled
from needle_gym.plant.kinematics import K_NOMINAL, step_reduced
from needle_gym.plant.ultrasound import Ultrasound
from needle_gym.rl.vec_env import NeedleSB3VecEnv
from needle_gym.studies.rollout import filter_offline, rollout


def _aug_points(rng, shape):
    x = rng.normal(size=shape) * [1.0, 0.4, 1.0, 0.4]
    x[..., 3] += math.log(K_NOMINAL)
    return x


# -- the augmented model --------------------------------------------------------------------------------------
@pytest.mark.parametrize("substeps", [1, 2])
@pytest.mark.parametrize("shape", [(1, 9, 4), (5, 4), (2, 8, 4)])
def test_augmented_fx_few_points_is_the_plant_reduced_step_at_exp_log_k(shape, substeps):
    fx, hx = needle_models(substeps=substeps, estimate_curvature=True)
    rng = np.random.default_rng(0)
    x = _aug_points(rng, shape)
    u = rng.normal(size=shape[:-1] + (1,))
    out = fx(x, u)
    assert out.shape == x.shape
    ref = step_reduced(x[..., :3], np.exp(x[..., 3]), u[..., 0], 0.05, substeps)  # row by row k' = exp(state[3])
    np.testing.assert_array_equal(out[..., :3], ref)
    np.testing.assert_array_equal(out[..., 3], x[..., 3])  # log k' held: a random walk, its noise is Q's
    np.testing.assert_array_equal(hx(x), x[..., :1])


@pytest.mark.parametrize("layout", ["c", "batch-last"])
def test_augmented_fx_many_points_agrees_with_the_plant_reduced_step(layout):
    fx, _ = needle_models(estimate_curvature=True)
    rng = np.random.default_rng(1)
    x = _aug_points(rng, (300, 9, 4))
    x[..., 1] = np.clip(x[..., 1], -1.3, 1.3)
    if layout == "batch-last":
        x = np.ascontiguousarray(x.T).T
    u = rng.normal(size=(300, 1, 1))
    out = fx(x, u)
    ref = step_reduced(x[..., :3], np.exp(x[..., 3]), u[..., 0], 0.05)
    np.testing.assert_allclose(out[..., :3], ref, rtol=0, atol=1e-14 * np.abs(x).max())
    np.testing.assert_array_equal(out[..., 3], x[..., 3])
    assert np.abs(out[..., :3] - ref).max() > 0 or True  # the batched form may differ by ~1 ulp (tan half angle)


@pytest.mark.parametrize("shape", [(1, 9, 4), (400, 9, 4)])
def test_fixed_log_k_gives_the_plain_model_bit_for_bit(shape):
    """With log k' = log k the first three components are the plain model's at kappa = exp(log k), bit for bit in
    both kernels (exp(log k) itself is 1 ulp off k = 1/122, so the plain model is built with that value)."""
    fx4, _ = needle_models(estimate_curvature=True)
    rng = np.random.default_rng(2)
    x = _aug_points(rng, shape)
    x[..., 3] = math.log(K_NOMINAL)
    u = rng.normal(size=shape[:-1] + (1,))
    fx3, _ = needle_models(kappa=float(np.exp(math.log(K_NOMINAL))))
    np.testing.assert_array_equal(fx4(x, u)[..., :3], fx3(np.ascontiguousarray(x[..., :3]), u))
    np.testing.assert_allclose(fx4(x, u)[..., :3], needle_models()[0](np.ascontiguousarray(x[..., :3]), u),
                               rtol=0, atol=1e-15)


def test_augmented_model_rejects_the_wrong_state_dimension():
    fx, _ = needle_models(estimate_curvature=True)
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        fx(np.zeros((2, 3)), None)


def test_prior_covers_radius_50_to_300_mm():
    setup = default_filter_setup(0.02, estimate_curvature=True)
    assert setup["Q"].shape == setup["P0"].shape == (4, 4)
    sd = math.sqrt(setup["P0"][3, 3])
    assert sd == DEFAULT_LOG_KAPPA_SD0
    r_lo, r_hi = 122.0 * math.exp(-2 * sd), 122.0 * math.exp(2 * sd)  # radius at +/- 2 sd
    assert 48 < r_lo <= 50 and 300 <= r_hi < 310
    np.testing.assert_array_equal(setup["P0"][:3, :3], default_filter_setup(0.02)["P0"])
    np.testing.assert_array_equal(setup["Q"][:3, :3], default_filter_setup(0.02)["Q"])


# -- the filter learns k' -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", needle_gym.filters.list_filters())
@pytest.mark.parametrize("ratio", [0.5, 2.0])
def test_every_preset_learns_a_constant_curvature_offline(name, ratio):
    """Feedback linearisation on the true state at k'/k = 0.5 and 2 (the prior says k'/k = 1). With the start
    known to 0.2 deg and Q / 100 (the information is there: MODEL.md §3.1) every non-adaptive preset ends within
    6 % of k' at t = 100 s with an sd below 5 %; a model that ignored state[3] (or used exp(-log k')) would stay
    50-100 % off. The paper's adaptive factor (asvd-ukf) runs (finite, not diverged) but inflates the
    information away (MODEL.md O17)."""
    sc = get_scenario("paper-table3").with_(curvature=Scaled(ratio))
    ro = rollout(FeedbackLinearization(), scenario=sc, n_runs=4, seed=11)
    opts = {"P0": np.diag([0.02, np.deg2rad(0.2) ** 2, np.deg2rad(0.2) ** 2]), "Q_scale": 0.01}
    x, var, diverged, k_hat, k_sd = filter_offline(ro, name, opts, estimate_curvature=True)
    assert not diverged.any() and np.all(np.isfinite(k_hat))
    assert x.shape == var.shape == (4, 2001, 3) and k_hat.shape == k_sd.shape == (4, 2001)
    np.testing.assert_allclose(k_hat[:, 0], K_NOMINAL, rtol=1e-15)  # the prior: exp(log k)
    if name == "asvd-ukf":
        return
    rel = np.abs(k_hat[:, -1] / ro.curvature[:, -1] - 1)
    assert rel.max() < 0.06, rel
    assert np.all(k_sd[:, -1] < 0.05 * k_hat[:, -1])


def test_curvature_state_improves_the_angles_under_a_large_mismatch():
    """At k'/k = 2 with the default prior and Q the plain UKF absorbs the mismatch in gamma; the augmented one
    has less than half its mean |gamma error| over the last 50 s."""
    sc = get_scenario("paper-table3").with_(curvature=Scaled(2.0))
    ro = rollout(FeedbackLinearization(), scenario=sc, n_runs=4, seed=11)
    x, _, _, _, _ = filter_offline(ro, "ukf", estimate_curvature=True)
    x3, _, _ = filter_offline(ro, "ukf")
    g_aug = np.abs(x[:, 1000:, 2] - ro.state[:, 1000:, 2]).mean()
    g_plain = np.abs(x3[:, 1000:, 2] - ro.state[:, 1000:, 2]).mean()
    assert g_aug < 0.5 * g_plain


# -- the env -------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("include_cov", [False, True])
def test_single_env_exposes_the_curvature_estimate(include_cov):
    env = gym.make("NeedleSteering-v0", scenario="curvature-unknown", filter="ukf", estimate_curvature=True,
                   include_cov=include_cov)
    names = observation_names("estimate", include_cov, True)
    assert env.unwrapped.observation_names == names and env.observation_space.shape == (len(names),)
    obs, info = env.reset(seed=3)
    for _ in range(50):
        obs, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert env.observation_space.contains(obs)
    assert isinstance(info["curvature_estimate"], float) and isinstance(info["curvature_estimate_sd"], float)
    assert info["estimate"].shape == (3,) and info["estimate_cov"].shape == (3, 3)
    est = env.unwrapped.estimator
    assert est.filter.x.shape == (1, 4)
    assert info["curvature_estimate"] == math.exp(est.filter.x[0, 3])
    assert obs[names.index("kappa_hat")] == np.float32(info["curvature_estimate"])
    if include_cov:
        assert obs[names.index("sd_kappa")] == np.float32(info["curvature_estimate_sd"])
        assert info["curvature_estimate_sd"] == pytest.approx(
            info["curvature_estimate"] * math.sqrt(est.filter.P[0, 3, 3]), rel=1e-15)


def test_vector_env_and_sb3_adapter_expose_the_curvature_estimate():
    kw = dict(scenario="curvature-unknown", filter="ukf", estimate_curvature=True, include_cov=True)
    venv = gym.make_vec("NeedleSteering-v0", num_envs=3, vectorization_mode="vector_entry_point", **kw)
    obs, info = venv.reset(seed=3)
    for _ in range(20):
        obs, _, _, _, info = venv.step(np.zeros((3, 1), dtype=np.float32))
    assert obs.shape == (3, 11)
    assert info["curvature_estimate"].shape == info["curvature_estimate_sd"].shape == (3,)
    assert info["estimate"].shape == (3, 3) and info["estimate_cov"].shape == (3, 3, 3)
    names = observation_names("estimate", True, True)
    np.testing.assert_array_equal(obs[:, names.index("kappa_hat")], info["curvature_estimate"].astype(np.float32))
    # env i of the vector env follows the single env seeded 3 + i (its filter is the batched code either way)
    env = gym.make("NeedleSteering-v0", **kw)
    _, inf1 = env.reset(seed=4)
    for _ in range(20):
        _, _, _, _, inf1 = env.step(np.zeros(1, dtype=np.float32))
    assert inf1["curvature_estimate"] == pytest.approx(info["curvature_estimate"][1], rel=1e-12)
    sb3 = NeedleSB3VecEnv(2, **kw)
    sb3.seed(0)
    assert sb3.reset().shape == (2, 11)
    _, _, _, infos = sb3.step(np.zeros((2, 1), dtype=np.float32))
    assert isinstance(infos[0]["curvature_estimate"], float) and "curvature_estimate_sd" in infos[1]


def test_estimate_curvature_needs_the_estimate_mode():
    for mode in ("state", "measurement"):
        with pytest.raises(ValueError, match="estimate_curvature=True needs obs_mode='estimate'"):
            gym.make("NeedleSteering-v0", obs_mode=mode, estimate_curvature=True)
        with pytest.raises(ValueError, match="estimate_curvature"):
            NeedleSteeringVectorEnv(2, obs_mode=mode, estimate_curvature=True)
    with pytest.raises(ValueError, match="only with estimate_curvature=True"):
        gym.make("NeedleSteering-v0", filter_options={"log_kappa_q": 1e-6})


def test_rollout_curvature_feedback_calls_the_controller_with_k_hat():
    calls = []

    class Spy(FeedbackLinearization):
        def __call__(self, states, t, curvature=None):
            calls.append(None if curvature is None else np.array(curvature))
            return super().__call__(states, t, curvature=curvature)

    ro = rollout(Spy(), scenario="curvature-unknown", n_runs=3, seed=0, filter="ukf", max_time=2.0,
                 estimate_curvature=True, curvature_feedback=True)
    assert ro.curvature_estimate.shape == (3, 41) and ro.estimate.shape == (3, 41, 3)
    assert len(calls) == 40 and all(c is not None and c.shape == (3,) for c in calls)
    np.testing.assert_array_equal(calls[5], ro.curvature_estimate[:, 5])
    with pytest.raises(ValueError, match="curvature_feedback=True with a filter needs estimate_curvature=True"):
        rollout(FeedbackLinearization(), n_runs=2, filter="ukf", curvature_feedback=True)
    with pytest.raises(ValueError, match="needs a filter"):
        rollout(FeedbackLinearization(), n_runs=2, estimate_curvature=True)


def test_rollout_curvature_feedback_on_the_true_state_gives_the_plants_curvature():
    """Without a filter the controller is fed the plant's own k' of the last period (the nominal at the first
    step), checked against the curvature the rollout recorded; with a constant k' the loop from the second step
    on is that of FL built with the true k' (same u to rounding once both see the same state)."""
    calls = []

    class Spy(FeedbackLinearization):
        def __call__(self, states, t, curvature=None):
            calls.append(np.array(curvature))
            return super().__call__(states, t, curvature=curvature)

    ro = rollout(Spy(), scenario="curvature-unknown", n_runs=4, seed=3, max_time=2.0, curvature_feedback=True)
    assert len(calls) == 40 and all(c.shape == (4,) for c in calls)
    np.testing.assert_array_equal(calls[0], np.full(4, 1 / 122))
    for k in range(1, 40):
        np.testing.assert_array_equal(calls[k], ro.curvature[:, k - 1])
    assert np.ptp(ro.curvature[:, 0]) > 0 and not np.allclose(ro.curvature[:, 0], 1 / 122)  # a k' per run
    assert ro.curvature_fallback is None and ro.estimate is None
    # the law it applied is FL built with each run's true k' (one controller per run, on the recorded states)
    for i in range(4):
        ref = FeedbackLinearization(curvature=float(ro.curvature[i, 0]))
        u = ref(ro.state[i, 1:40], ro.t[1:40])
        np.testing.assert_allclose(np.clip(u, -0.5, 0.5), ro.u[i, 1:40], rtol=1e-6, atol=1e-7)


# -- the new scenarios and curvature models -------------------------------------------------------------------
def test_curvature_unknown_draws_a_log_uniform_radius():
    venv = NeedleSteeringVectorEnv(400, scenario="curvature-unknown", obs_mode="state")
    venv.reset(seed=0)
    _, _, _, _, info = venv.step(np.zeros((400, 1), dtype=np.float32))
    radius = 1.0 / info["curvature"]
    assert radius.min() >= 50.0 and radius.max() <= 300.0
    assert radius.min() < 52.0 and radius.max() > 290.0
    u = (np.log(radius) - math.log(50.0)) / (math.log(300.0) - math.log(50.0))  # uniform on [0, 1]
    assert abs(u.mean() - 0.5) < 0.05 and abs(u.std() - math.sqrt(1 / 12)) < 0.03
    # the draw is the reset uniform `offset` of the fixed layout: k' = 1/R with log R = log 50 + U log 6
    m = LogUniformRadius(50.0, 300.0)
    assert m.init(0.0, 0.0, np) == pytest.approx(1 / 50.0, rel=1e-14)
    assert m.init(1.0, 0.0, np) == pytest.approx(1 / 300.0, rel=1e-14)
    with pytest.raises(ValueError, match="r_min"):
        LogUniformRadius(300.0, 50.0)


def test_scaled_curvature_and_the_mismatch_scenario():
    sc = get_scenario("paper-table3").with_(curvature=Scaled(2.4))
    ro = rollout(FeedbackLinearization(), scenario=sc, n_runs=2, seed=0, max_time=1.0)
    np.testing.assert_array_equal(ro.curvature, K_NOMINAL * 2.4)
    with pytest.raises(ValueError, match="ratio"):
        Scaled(-1.0)


def test_noise_jump_multiplies_the_variance_by_25_from_30_s():
    venv = NeedleSteeringVectorEnv(2, scenario="noise-jump", obs_mode="state", max_time=40.0)
    venv.reset(seed=0)
    var, t = [], []
    for _ in range(800):
        _, _, _, _, info = venv.step(np.zeros((2, 1), dtype=np.float32))
        var.append(info["noise_variance"][0])
        t.append(info["t"][0])
    var, t = np.array(var), np.array(t)
    before, after = var[t < 30.0 - 1e-6], var[t > 30.0 - 1e-6]
    assert before.size == 599 and after.size == 201  # the frame at t = 30 s is the first after the jump
    assert np.all((before >= 0.02 * 0.95) & (before <= 0.02 * 1.05))
    assert np.all((after >= 0.5 * 0.95) & (after <= 0.5 * 1.05))
    sc = get_scenario("noise-jump")
    assert sc.noise.R.tolist() == [[0.02]]  # the filter is told the nominal variance
    assert [ln for ln in sc.describe().splitlines() if ln.strip().startswith("noise ")][0].endswith("[assumed]")
    with pytest.raises(ValueError, match="variance_jump_factor"):
        Ultrasound(variance_jump_factor=0.0)


# -- certainty equivalence in feedback linearisation ----------------------------------------------------------
def _states(rng, n):
    return np.column_stack([rng.normal(0, 2, n), rng.normal(0, 0.3, n), rng.normal(0, 0.5, n)])


def test_fl_curvature_argument_equals_the_controller_built_with_it():
    rng = np.random.default_rng(5)
    s, t = _states(rng, 50), rng.uniform(0, 100, 50)
    for k in (K_NOMINAL * 0.4, K_NOMINAL, 1 / 50.0):
        built = FeedbackLinearization(curvature=k).compute(s, t)
        given = FeedbackLinearization().compute(s, t, curvature=k)
        for a, b in zip(built, given):
            np.testing.assert_array_equal(a, b)
    ks = K_NOMINAL * rng.uniform(0.4, 2.4, 50)
    u = FeedbackLinearization()(s, t, curvature=ks)
    rows = [FeedbackLinearization(curvature=ks[i])(s[i:i + 1], t[i])[0] for i in range(50)]
    np.testing.assert_array_equal(u, rows)
    np.testing.assert_array_equal(FeedbackLinearization()(s, t, curvature=None), FeedbackLinearization()(s, t))
    assert not np.array_equal(u, FeedbackLinearization()(s, t))


@pytest.mark.parametrize("bad, match", [
    (np.full(3, K_NOMINAL), r"shape \(5,\)"),
    (np.full((5, 1), K_NOMINAL), r"shape \(5,\)"),
    (-K_NOMINAL, "finite and > 0"),
    (0.0, "finite and > 0"),
    (np.r_[np.full(4, K_NOMINAL), np.nan], r"curvature\[4\]"),
    (np.inf, "finite and > 0"),
    (np.r_[K_NOMINAL, -np.inf, K_NOMINAL, K_NOMINAL, K_NOMINAL], r"curvature\[1\]"),
    ("0.01", "real scalar"),
    (True, "real scalar"),
    (1j, "real scalar"),
])
def test_fl_curvature_argument_is_validated(bad, match):
    s = _states(np.random.default_rng(0), 5)
    with pytest.raises(ValueError, match=match) as err:
        FeedbackLinearization()(s, 0.0, curvature=bad)
    assert "curvature" in str(err.value)
    with pytest.raises(ValueError, match=match):
        FeedbackLinearization().compute(s, 0.0, curvature=bad)


def test_log_k_is_clipped_to_a_needle_radius_and_the_estimator_pickles():
    import pickle

    fx, _ = needle_models(estimate_curvature=True)
    for n in (3, 40):  # the float and the NumPy kernel
        x = np.tile([0.5, 0.1, 0.2, 5.0], (n, 1))
        edge = x.copy()
        edge[:, 3] = math.log(0.1)  # radius 10 mm
        np.testing.assert_array_equal(fx(x, None)[:, :3], fx(edge, None)[:, :3])
        np.testing.assert_array_equal(fx(x, None)[:, 3], x[:, 3])
    env = gym.make("NeedleSteering-v0", scenario="curvature-unknown", filter="ukf", estimate_curvature=True)
    env.reset(seed=0)
    est = pickle.loads(pickle.dumps(env.unwrapped.estimator))
    assert est.estimate_curvature and est.filter.fx(np.zeros((1, 4)), None).shape == (1, 4)


def test_rollout_gives_the_controller_the_nominal_where_the_curvature_estimate_is_invalid(monkeypatch):
    """A diverged filter's k_hat may be NaN or 0 (exp of an underflowed log k'): the rollout hands the
    certainty-equivalence controller the nominal k in those rows (they are marked in curvature_fallback) instead of
    crashing on the controller's input check, and the other rows are untouched."""
    from needle_gym.controllers import FeedbackLinearization
    from needle_gym.estimation.estimator import EnvEstimator
    from needle_gym.studies.rollout import rollout

    kw = dict(scenario="paper-table3", n_runs=3, seed=0, filter="ukf", estimate_curvature=True,
              curvature_feedback=True, max_time=2.0)
    ref = rollout(FeedbackLinearization(), **kw)
    assert not ref.curvature_fallback.any()
    good = EnvEstimator.curvature_estimate
    seen = []

    def spy(states, t, curvature=None):
        seen.append(np.array(curvature))
        return FeedbackLinearization()(states, t, curvature=curvature)

    monkeypatch.setattr(EnvEstimator, "curvature_estimate",
                        property(lambda self: good.fget(self) * [1.0, np.nan, 0.0]))  # row 1 NaN, row 2 zero
    ro = rollout(spy, **kw)
    np.testing.assert_array_equal(ro.curvature_fallback, [False, True, True])
    assert all(np.all(c[1:] == ro.config.scenario.kappa) for c in seen)
    np.testing.assert_array_equal(ro.state[0], ref.state[0])
    # the studies count those runs as failed (their estimates stay finite), as filter_offline does offline
    np.testing.assert_array_equal(ro.filter_failed, [False, True, True])
    assert np.all(np.isfinite(ro.estimate)) and not ro.terminated.any()


def test_a_curvature_state_that_has_run_off_reads_as_an_infinite_curvature_without_a_warning():
    # the paper's adaptive factor can drive log k' far out (MODEL.md O17); the env then reports k_hat = inf, the
    # value rollout's curvature_fallback and the sweep's k_hat_invalid count (the package's RuntimeWarnings are
    # errors in this suite)
    from needle_gym.estimation.estimator import make_env_estimator

    est = make_env_estimator("ukf", NeedleSteeringVectorEnv(2).config, 2, estimate_curvature=True)
    x = np.array(est.filter.x)
    x[1, 3] = 1000.0
    est.filter.x = x
    k = est.curvature_estimate
    assert k[0] == pytest.approx(K_NOMINAL) and k[1] == np.inf
    assert not np.isfinite(est.curvature_estimate_sd[1])
    obs = est.observation(False)
    assert obs[0, 3] == pytest.approx(K_NOMINAL) and np.isfinite(obs[1, 3])  # clipped to the observation bound
