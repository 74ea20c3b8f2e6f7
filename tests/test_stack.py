"""The recommended stack (needle_gym.stack, needle_gym.studies.stack_tuning, stack_table): the scheduled gain
equals a pole-placement design at the scaled poles, the start prior is what the scenario says, the stack's env
kwargs build every env kind, its controller gets k_hat from the loops, the gains record is written by code and
read back, bad input is refused by name."""

import json
import math

import control
import gymnasium as gym
import numpy as np
import pytest

import needle_gym
from needle_gym.controllers import K_NOMINAL, BoundedFeedbackLinearization, FeedbackLinearization, to_normalized_action
from needle_gym.estimation.estimator import START_SD_FLOOR, filter_prior
from needle_gym.stack import load_gains, recommended, stack_controller

_A = np.diag([1.0, 1.0], k=1)
_B = np.array([[0.0], [0.0], [1.0]])


@pytest.mark.parametrize("poles", [(-0.2, -0.2, -0.2), (-0.3, -0.2, -0.1)])
@pytest.mark.parametrize("a", [0.5, 1.0, 2.0])
def test_the_scheduled_gain_is_acker_at_the_poles_scaled_by_the_curvature_ratio(poles, a):
    ctrl = BoundedFeedbackLinearization(poles=poles, schedule=a)
    ks = np.array([0.4, 1.0, 2.4]) * K_NOMINAL
    K = ctrl.gain(ks)
    for k, row in zip(ks, K):
        c = (k / K_NOMINAL) ** a
        ref = control.acker(_A, _B, [p * c for p in poles])  # python-control's design at the scaled poles
        np.testing.assert_allclose(row, np.asarray(ref).ravel(), rtol=1e-10)
    assert ctrl.gain(K_NOMINAL).shape == (1, 3)


def test_a_scheduled_law_at_the_design_curvature_is_the_fixed_one_and_elsewhere_it_is_not():
    rng = np.random.default_rng(0)
    s = np.column_stack([rng.uniform(-4, 1, 50), rng.uniform(-0.3, 0.3, 50), rng.uniform(-0.8, 0.8, 50)])
    fixed = BoundedFeedbackLinearization(poles=(-0.2,) * 3, rho=0.9)
    sched = BoundedFeedbackLinearization(poles=(-0.2,) * 3, rho=0.9, schedule=0.5)
    np.testing.assert_array_equal(fixed(s, 0.0, curvature=K_NOMINAL), sched(s, 0.0, curvature=K_NOMINAL))
    k = np.full(50, 0.4 * K_NOMINAL)
    slow = BoundedFeedbackLinearization(poles=(-0.2 * 0.4 ** 0.5,) * 3, rho=0.9)  # the design at the scaled poles
    np.testing.assert_allclose(sched(s, 0.0, curvature=k), slow(s, 0.0, curvature=k), rtol=1e-9, atol=1e-15)
    assert not np.allclose(sched(s, 0.0, curvature=k), fixed(s, 0.0, curvature=k))


@pytest.mark.parametrize("bad", [-0.1, 2.5, math.nan, True, "0.5"])
def test_a_bad_schedule_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="schedule"):
        BoundedFeedbackLinearization(schedule=bad)


def test_fl_without_a_schedule_is_unchanged_bit_for_bit():
    rng = np.random.default_rng(1)
    s = np.column_stack([rng.uniform(-0.5, 0.5, 20), rng.uniform(-0.05, 0.05, 20), rng.uniform(-0.1, 0.1, 20)])
    assert np.array_equal(BoundedFeedbackLinearization(rho=0.99)(s, 1.0), FeedbackLinearization()(s, 1.0))


def _config(scenario):
    return needle_gym.NeedleSteeringVectorEnv(1, scenario=scenario).config


@pytest.mark.parametrize("aug", [False, True])
def test_the_scenario_start_prior_is_the_start_distribution_with_a_floor(aug):
    x0, P0, *_ = filter_prior(_config("wide-start"), {"start_prior": "scenario"}, aug)
    np.testing.assert_array_equal(np.diag(P0)[:3], [1.5 ** 2, START_SD_FLOOR[1] ** 2, START_SD_FLOOR[2] ** 2])
    np.testing.assert_array_equal(x0[:3], needle_gym.get_scenario("wide-start").start)
    _, P_paper, *_ = filter_prior(_config("paper-table3"), {"start_prior": "scenario"}, aug)
    np.testing.assert_array_equal(np.diag(P_paper)[:3], np.square(START_SD_FLOOR))
    _, P_design, *_ = filter_prior(_config("wide-start"), None, aug)
    _, P_named, *_ = filter_prior(_config("wide-start"), {"start_prior": "design"}, aug)
    np.testing.assert_array_equal(P_design, P_named)  # the default is the design prior
    assert P_design[1, 1] == pytest.approx(np.radians(2.0) ** 2)
    if aug:  # the curvature prior is not the start's
        assert P0[3, 3] == P_design[3, 3] and P0[3, 3] == pytest.approx(0.45 ** 2)


@pytest.mark.parametrize("bad", ["paper", None, 1])
def test_a_bad_start_prior_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="start_prior"):
        filter_prior(_config("nominal"), {"start_prior": bad})


@pytest.mark.parametrize("bad", [0, -0.5, math.nan, math.inf, True, "0.5", None])
def test_recommended_refuses_a_bad_u_max(bad):
    with pytest.raises(ValueError, match="u_max"):
        recommended(bad)


def test_recommended_takes_the_gain_set_tuned_nearest_in_log_u_max():
    sets = {e["u_max"]: e["chosen"] for e in json.load(open(needle_gym.stack.RECORD))["sets"]}
    assert set(sets) == {0.5, 0.01}
    for u, ref in ((0.5, 0.5), (0.3, 0.5), (0.05, 0.01), (0.01, 0.01), (0.001, 0.01)):
        env_kwargs, ctrl = recommended(u)
        assert ctrl.u_max == u and env_kwargs["u_max"] == u
        assert ctrl.requested_poles[0] == pytest.approx(-sets[ref]["pole"])
        assert ctrl.schedule == sets[ref]["schedule"] and ctrl.rho == sets[ref]["rho"]
        assert env_kwargs["filter_options"] == {"Q_scale": sets[ref]["Q_scale"], "start_prior": "scenario"}


def test_the_stack_env_kwargs_build_the_single_env_the_vector_env_and_the_sb3_adapter():
    from needle_gym.rl.vec_env import make_sb3_vec_env

    env_kwargs, ctrl = recommended()
    env = gym.make("NeedleSteering-v0", scenario="curvature-unknown", max_time=2.0, **env_kwargs)
    obs, info = env.reset(seed=3)
    for _ in range(5):
        u = ctrl(info["estimate"][None], info["t"], curvature=info["curvature_estimate"])
        obs, _, term, trunc, info = env.step(to_normalized_action(u, ctrl.u_max))
    assert np.isfinite(obs).all() and info["curvature_estimate"] > 0
    venv = gym.make_vec("NeedleSteering-v0", num_envs=3, vectorization_mode="vector_entry_point",
                        scenario="curvature-unknown", max_time=2.0, **env_kwargs)
    obs_v, info_v = venv.reset(seed=3)
    assert info_v["curvature_estimate"].shape == (3,)
    sb3 = make_sb3_vec_env(2, scenario="curvature-unknown", max_time=2.0, **env_kwargs)
    assert sb3.reset().shape[0] == 2
    sb3.close()
    venv.close()
    env.close()


def test_the_loops_feed_the_stack_its_curvature_estimate():
    """rollout without curvature_feedback gives the stack k_hat because it says uses_curvature; a stack told
    nothing of it (the same gains, uses_curvature False) gets the nominal k and steers otherwise."""
    from needle_gym.studies.evaluate import evaluate_controller
    from needle_gym.studies.rollout import rollout

    env_kwargs, ctrl = recommended()
    kw = dict(scenario="curvature-unknown", n_runs=4, seed=5000, max_time=20.0)
    a = rollout(ctrl, **kw, **env_kwargs)
    b = rollout(ctrl, curvature_feedback=True, **kw, **env_kwargs)
    np.testing.assert_array_equal(a.u, b.u)
    blind = BoundedFeedbackLinearization(poles=ctrl.requested_poles, rho=ctrl.rho, schedule=ctrl.schedule)
    c = rollout(blind, **kw, **env_kwargs)
    assert not np.array_equal(a.u, c.u)
    seen = []

    class Spy:
        uses_curvature = True

        def __call__(self, states, t, curvature=None):
            seen.append(np.array(curvature))
            return np.zeros(len(states))

    evaluate_controller(Spy(), n_runs=3, seed=5000, scenario="curvature-unknown", max_time=1.0, **env_kwargs)
    assert seen and all(np.all(k > 0) for k in seen) and not np.allclose(seen[-1], K_NOMINAL)
    with pytest.raises(ValueError, match="estimate_curvature"):
        evaluate_controller(Spy(), n_runs=2, seed=5000, max_time=1.0, filter="ukf")


def test_the_gains_record_is_written_by_code_and_read_back(tmp_path, monkeypatch):
    from needle_gym.studies import stack_tuning as st

    cells = [c for c in st.stack_cells() if c.name in ("paper-table3", "k'/k = 0.4")]
    monkeypatch.setattr(st, "stack_cells", lambda: cells)
    monkeypatch.setitem(st.U_MAX_GRIDS, 0.5, {"pole": (0.1, 0.25), "rho": (0.9,), "schedule": (0.5,),
                                                "Q_scale": (1.0,)})
    monkeypatch.setattr(st, "REFINE", 2)
    record, table = str(tmp_path / "gains.json"), str(tmp_path / "gains.md")
    rec = st.run_stack_tuning(2, 3, workers=1, record=record, table=table, max_time=3.0, log=lambda *a: None)
    entry = rec["sets"][0]
    assert json.load(open(record)) == json.loads(json.dumps(rec))
    best = min(entry["refined"], key=lambda e: e["objective"])
    assert entry["chosen"] == best["gains"] and load_gains(0.5, record) == {k: float(v) for k, v in
                                                                            best["gains"].items()}
    refs = st._references()
    for e in entry["grid"] + entry["refined"]:  # each objective recomputed from its cells
        assert e["objective"] == st.objective(e["cells"], cells, refs)
    assert len(entry["grid"][0]["cells"]) == 2 and "Chosen: pole" in open(table).read()
    ctrl = stack_controller(load_gains(0.5, record))
    assert ctrl.uses_curvature and ctrl.requested_poles[0] == -entry["chosen"]["pole"]


def test_the_objective_charges_a_failed_run_more_than_any_precision():
    from needle_gym.studies.stack_tuning import objective, stack_cells

    cells = [c for c in stack_cells() if c.name in ("paper-table3", "noise-jump")]
    ok = [dict(cell="paper-table3", final=0.03, rmse=1.0, failed=0), dict(cell="noise-jump", final=0.04, rmse=1.0,
                                                                          failed=0)]
    assert objective(ok, cells, {"paper-table3": 1.0}) == pytest.approx(1.0)  # 0.03 / 0.03
    assert objective(ok, cells, {"paper-table3": 0.5}) == pytest.approx(1.0 / 0.55)  # RMSE over 1.1 x 0.5
    bad = [dict(ok[0]), dict(ok[1], final=0.001, failed=1)]
    assert objective(bad, cells, {}) == pytest.approx(2.0)


def test_a_bad_record_is_named(tmp_path):
    p = tmp_path / "r.json"
    p.write_text("{")
    with pytest.raises(ValueError, match="r.json"):
        load_gains(0.5, str(p))
    p.write_text(json.dumps({"sets": [{"u_max": 0.5, "chosen": {"pole": -1, "rho": 0.9, "schedule": 0,
                                                                  "Q_scale": 1}}]}))
    with pytest.raises(ValueError, match="invalid gains"):
        load_gains(0.5, str(p))


def test_the_table_picks_the_best_estimate_fed_row_and_the_best_tuned_baseline():
    from needle_gym.studies.stack_table import best_baseline_row, best_sweep_row

    sweep = [dict(variant="v", row="oracle (true state) + FL", final_last10="0.001", failed="0"),
             dict(variant="v", row="recommended", final_last10="0.002", failed="0"),
             dict(variant="v", row="a", final_last10="0.003", failed="1"),
             dict(variant="v", row="b", final_last10="0.02", failed="0"),
             dict(variant="w", row="c", final_last10="0.0", failed="0")]
    assert best_sweep_row(sweep, "v", "recommended")["row"] == "b"
    assert best_sweep_row(None, "v", "recommended") is None
    base = [dict(setting="s", controller="FL, default (-0.1 x3)", rmse_mm="0.1"),
            dict(setting="s", controller="bounded FL, tuned", rmse_mm="0.9"),
            dict(setting="s", controller="MPC", rmse_mm="0.8"),
            dict(setting="t", controller="MPC", rmse_mm="0.1")]
    assert best_baseline_row(base, "s")["controller"] == "MPC"
