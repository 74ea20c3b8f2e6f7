"""The SB3 VecEnv adapter and its wrappers: SB3's checks, options, the policy adapter's obs layout, and the adapter
chain (``make_sb3_vec_env``: VecActionRepeat / VecObservationHistory on the batched adapter) against two references
built from single envs (:func:`_pair`):

* ``"wrappers"``: the same VecActionRepeat / VecObservationHistory on a DummyVecEnv of plain single envs: checks the
  batched adapter under the wrappers;
* ``"twins"``: a DummyVecEnv of the independent single-env twins (``make_single_env(action_repeat=k, history=h,
  ...)``: Gymnasium ``ActionRepeat`` / ``ObservationHistory`` per env): checks the wrappers too. Only where the
  episode-end conventions agree: k = 1, or episodes that end on decision boundaries (the twin ends a decision
  where its episode ends; VecActionRepeat restarts that env and plays a = 0 for the rest of the decision)."""

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.env_checker import check_env  # noqa: E402
from stable_baselines3.common.utils import check_for_correct_spaces  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan, VecNormalize  # noqa: E402

from needle_gym.rl.env_wrappers import ActionRepeat, make_single_env  # noqa: E402
from needle_gym.rl.vec_env import NeedleSB3VecEnv, make_sb3_vec_env  # noqa: E402


def _single(**kw):
    """One plain env that reports each period's ``sq_err`` (``ActionRepeat`` with k = 1), as the adapter does."""
    return ActionRepeat(make_single_env(**kw), 1)


def _twin(k, h, **kw):
    """One single-env twin: ``make_single_env(action_repeat=k, history=h, ...)`` (k = 1: in ``ActionRepeat(., 1)``
    for its ``sq_err``)."""
    env = make_single_env(action_repeat=k, history=h, **kw)
    return env if k > 1 else ActionRepeat(env, 1)


def _pair(n, k, h, vec_cls=DummyVecEnv, reference="wrappers", **kw):
    """The adapter chain and a reference of ``n`` single envs in ``vec_cls``: ``"wrappers"``, the same
    action-repeat / history VecEnv wrappers on plain single envs; ``"twins"``, the single-env twins (module
    docstring)."""
    hist = {key: kw.pop(key) for key in ("history_stride", "history_reduce") if key in kw}
    ours = make_sb3_vec_env(n, action_repeat=k, history=h, **hist, **kw)
    if reference == "twins":
        ref = vec_cls([lambda: _twin(k, h, **hist, **kw) for _ in range(n)])
    elif reference == "wrappers":
        ref = make_sb3_vec_env(action_repeat=k, history=h, **hist,
                               venv=vec_cls([lambda: _single(**kw) for _ in range(n)]))
    else:
        raise ValueError(f"reference must be 'wrappers' or 'twins', got {reference!r}")
    return ours, ref


#: both references of :func:`_pair`, for the tests where both apply
REFERENCES = pytest.mark.parametrize("reference", ["wrappers", "twins"])


def _compare_step(o1, r1, d1, i1, o2, r2, d2, i2):
    np.testing.assert_allclose(o1, o2, atol=1e-5)
    np.testing.assert_allclose(r1, r2, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(d1, d2)
    for a, b in zip(i1, i2):
        assert a["TimeLimit.truncated"] == b["TimeLimit.truncated"]
        assert ("terminal_observation" in a) == ("terminal_observation" in b)
        if "terminal_observation" in b:
            np.testing.assert_allclose(a["terminal_observation"], b["terminal_observation"], atol=1e-5)
        np.testing.assert_allclose(a["sq_err"], b["sq_err"], rtol=1e-6, atol=1e-9)
        assert a["periods"] == b["periods"]


def _run_against_dummy(ours, ref, seed, rng_seed, steps=40):
    """Seed both, compare the reset and ``steps`` steps of random actions."""
    ours.seed(seed), ref.seed(seed)
    np.testing.assert_allclose(ours.reset(), ref.reset(), atol=1e-6)
    rng = np.random.default_rng(rng_seed)
    for _ in range(steps):
        a = rng.uniform(-1, 1, (ours.num_envs, 1)).astype(np.float32)
        _compare_step(*ours.step(a), *ref.step(a))


def _run_alternating(ours, ref, seed, steps, every, low):
    """Seed both, compare the reset and ``steps`` steps of full rotation for ``every`` decisions, then ``low``, in
    turn (terminations inside held actions); return ``ours``' (dones, infos) of every step."""
    ours.seed(seed), ref.seed(seed)
    np.testing.assert_allclose(ours.reset(), ref.reset(), atol=1e-6)
    seen = []
    for t in range(steps):
        a = np.full((ours.num_envs, 1), 1.0 if (t // every) % 2 == 0 else low, np.float32)
        out1, out2 = ours.step(a), ref.step(a)
        _compare_step(*out1, *out2)
        seen.append((out1[2], out1[3]))
    return seen


def _plain_frames_and_stacked(steps, **history):
    """The single frames of ``steps`` periods after a reset (seed 1; reset frame first) and the stacked
    observation of an env with the ``history`` options after the same periods."""
    frames = []
    venv = NeedleSB3VecEnv(1, obs_mode="measurement", max_time=3.0)
    venv.seed(1)
    frames.append(venv.reset()[0])
    stacked = make_sb3_vec_env(1, obs_mode="measurement", max_time=3.0, **history)
    stacked.seed(1)
    stacked.reset()
    for t in range(steps):
        a = np.full((1, 1), 0.1 * (t % 3), np.float32)
        frames.append(venv.step(a)[0][0])
        o = stacked.step(a)[0][0]
    return frames, o


def _fake_model(dim, action=0.0):
    """A stand-in SB3 model on ``dim`` observations: records what it is shown, answers ``action``."""
    from gymnasium import spaces

    class Fake:
        observation_space = spaces.Box(-1e3, 1e3, (dim,), np.float32)
        seen = []

        def predict(self, x, deterministic=True):
            self.seen.append(x.copy())
            return np.full((x.shape[0], 1), action, np.float32), None

    return Fake()


@REFERENCES
@pytest.mark.parametrize("mode", ["state", "measurement"])
def test_k1_chain_equals_single_envs_across_terminations_and_truncations(mode, reference):
    # k = 1: exact, across terminations (full rotation drives |gamma| past 80 deg) and time-limit truncations
    ours, ref = _pair(3, 1, 3, obs_mode=mode, max_time=4.0, reference=reference)
    assert ours.seed(7) == ref.seed(7) == [7, 8, 9]
    np.testing.assert_allclose(ours.reset(), ref.reset(), atol=1e-6)
    rng = np.random.default_rng(1)
    ends = 0
    for t in range(250):
        a = np.ones((3, 1), np.float32) if t < 120 else rng.uniform(-0.3, 0.3, (3, 1)).astype(np.float32)
        out1, out2 = ours.step(a), ref.step(a)
        _compare_step(*out1, *out2)
        ends += int(out1[2].sum())
    assert ends >= 6


@REFERENCES
def test_action_repeat_chain_equals_single_envs_when_episodes_end_on_decision_boundaries(reference):
    ours, ref = _pair(2, 10, 4, obs_mode="measurement", max_time=3.0, reference=reference)
    ours.seed(3), ref.seed(3)
    np.testing.assert_allclose(ours.reset(), ref.reset(), atol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(20):  # 6 decisions per episode: 3 truncations per env
        a = rng.uniform(-1, 1, (2, 1)).astype(np.float32)
        _compare_step(*ours.step(a), *ref.step(a))
    # the reward of a decision is the sum over its 10 periods
    info = ours.step(np.zeros((2, 1), np.float32))[3]
    assert info[0]["periods"] == 10


@REFERENCES
def test_action_repeat_chain_equals_single_envs_up_to_a_termination_inside_a_decision(reference):
    # up to the first episode end only: there the two references' conventions part (module docstring)
    ours, ref = _pair(2, 10, 1, obs_mode="state", max_time=20.0, reference=reference)
    assert ours.observation_space == ref.observation_space
    ours.seed(0), ref.seed(0)
    ours.reset(), ref.reset()
    a = np.ones((2, 1), np.float32)
    for _ in range(10):
        o1, r1, d1, i1 = ours.step(a)
        o2, r2, d2, i2 = ref.step(a)
        np.testing.assert_allclose(r1, r2, rtol=1e-6)
        np.testing.assert_array_equal(d1, d2)
        if d1.any():
            np.testing.assert_allclose(i1[0]["terminal_observation"], i2[0]["terminal_observation"], atol=1e-5)
            assert not i1[0]["TimeLimit.truncated"] and i1[0]["periods"] < 10
            break
    else:
        raise AssertionError("full rotation should terminate within 5 s")


@pytest.mark.parametrize("h", [1, 3])
def test_adapter_and_wrapped_single_envs_after_a_termination_inside_a_held_action(h):
    """The wrappers restart the ended env and play a = 0 for the rest of the decision on any VecEnv, so the adapter
    and DummyVecEnv of single envs stay equal step for step across terminations inside held actions."""
    ours, ref = _pair(3, 10, h, obs_mode="state", max_time=20.0, history_stride=2)
    seen = _run_alternating(ours, ref, seed=4, steps=40, every=8, low=-0.2)
    assert sum(1 for dones, infos in seen for d, i in zip(dones, infos) if d and i["periods"] < 10) >= 3


def test_adapter_chain_equals_the_same_wrappers_on_subproc_vec_env():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    def subproc(fns):
        return SubprocVecEnv(fns, start_method="fork")

    ours, ref = _pair(2, 5, 2, vec_cls=subproc, obs_mode="state", max_time=3.0, history_reduce="mean",
                      history_stride=3)
    try:
        _run_against_dummy(ours, ref, seed=2, rng_seed=5, steps=15)  # 12 decisions per episode: a truncation
    finally:
        ref.close()


def test_sb3_checks_and_api():
    check_env(make_single_env(action_repeat=10, history=4, obs_mode="measurement"))
    venv = make_sb3_vec_env(4, action_repeat=5, history=2, obs_mode="state", render_mode="rgb_array")
    check_for_correct_spaces(venv, make_single_env(history=2, obs_mode="state").observation_space,
                             venv.action_space)
    v = VecCheckNan(VecNormalize(venv), raise_exception=True)
    v.seed(0)
    obs = v.reset()
    assert obs.shape == (4, 12) and obs.dtype == np.float32
    for _ in range(3):
        obs, r, d, infos = v.step(np.stack([venv.action_space.sample() for _ in range(4)]))
    assert r.dtype == np.float32 and len(infos) == 4 and {"t", "state", "x_ref"} <= set(infos[0])
    assert venv.get_attr("u_max") == [0.5] * 4 and venv.get_attr("action_repeat", [1]) == [5]
    with pytest.raises(ValueError, match="all 4 envs"):
        venv.set_attr("u_max", 0.1, indices=[0])
    assert venv.env_is_wrapped(object) == [False] * 4
    img = venv.render()
    assert img.ndim == 3 and img.shape[2] == 3
    # reset options reach every env
    venv.set_options({"start_state": [1.0, 0.0, 0.0]})
    obs = venv.reset()
    np.testing.assert_allclose(obs[:, -6], 1.0)
    with pytest.raises(ValueError):
        make_sb3_vec_env(2, action_repeat=0)
    with pytest.raises(TypeError, match="make_sb3_vec_env"):  # the adapter is only the batched env now
        NeedleSB3VecEnv(2, action_repeat=3)


def test_observation_layout_names_what_the_env_observes():
    """The one layout (needle_gym.controllers.observation) names the env's components in order: state mode observes the
    true
    state, then the reference, its rate and the last action; estimate mode the filter's x and the sd's."""
    import gymnasium as gym

    from needle_gym.controllers.observation import observation_names

    env = gym.make("NeedleSteering-v0", obs_mode="state")
    names = observation_names("state")
    obs, info = env.reset(seed=3)
    obs, *_, info = env.step(np.array([0.4], np.float32))
    got = dict(zip(names, obs.tolist()))
    np.testing.assert_allclose([got["x"], got["beta"], got["gamma"]], info["state"], rtol=1e-6)
    assert got["x_ref"] == 0.0 and got["x_ref_rate"] == 0.0 and got["a_prev"] == pytest.approx(0.4)
    env = gym.make("NeedleSteering-v0", obs_mode="estimate", include_cov=True)
    names = observation_names("estimate", include_cov=True)
    obs, info = env.reset(seed=3)
    obs, *_, info = env.step(np.array([-0.2], np.float32))
    got = dict(zip(names, obs.tolist()))
    np.testing.assert_allclose([got["x_hat"], got["beta_hat"], got["gamma_hat"]], info["estimate"], rtol=1e-6)
    assert 0 < got["sd_x"] < 1 and got["a_prev"] == pytest.approx(-0.2)


@REFERENCES
def test_history_stride_chain_equals_single_envs_and_frames(reference):
    ours, ref = _pair(2, 2, 3, obs_mode="measurement", max_time=3.0, history_stride=4, reference=reference)
    assert ours.observation_space.shape == (15,)
    _run_against_dummy(ours, ref, seed=1, rng_seed=2)  # 30 decisions per episode: crosses a truncation
    # the frames are every 4th control period, oldest first, ending at the current one
    frames, o = _plain_frames_and_stacked(12, history=3, history_stride=4)
    np.testing.assert_allclose(o, np.concatenate([frames[4], frames[8], frames[12]]), atol=1e-6)


@REFERENCES
def test_history_mean_chain_equals_single_envs_and_averages_each_stride(reference):
    ours, ref = _pair(2, 2, 3, obs_mode="measurement", max_time=3.0, history_stride=4, history_reduce="mean",
                      reference=reference)
    _run_against_dummy(ours, ref, seed=1, rng_seed=2)
    # frame j = mean of the 4 periods ending at t - (2 - j) 4: 12 periods in 3 frames
    frames, o = _plain_frames_and_stacked(12, history=3, history_stride=4, history_reduce="mean")
    f = np.array(frames[1:], dtype=np.float64)
    np.testing.assert_allclose(o, f.reshape(3, 4, 5).mean(axis=1).ravel(), rtol=1e-6)
    with pytest.raises(ValueError, match="history_reduce"):
        make_sb3_vec_env(1, history=2, history_reduce="median")


def test_stack_history_rule():
    from needle_gym.controllers.history import history_window, stack_history

    buf = np.arange(2 * 6 * 1, dtype=np.float32).reshape(2, 6, 1)
    assert history_window(3, 2, "mean") == 6 and history_window(3, 2, "last") == 5
    np.testing.assert_array_equal(stack_history(buf, 3, 2, "mean")[1], [6.5, 8.5, 10.5])
    np.testing.assert_array_equal(stack_history(buf[:, 1:], 3, 2, "last")[0], [1, 3, 5])
    out = stack_history(buf, 6, 1)
    out[0, 0] = -1.0  # a copy, never a view of the buffer
    assert buf[0, 0, 0] == 0.0
    with pytest.raises(ValueError, match="needs 6"):
        stack_history(buf[:, 1:], 3, 2, "mean")
    # geometric: blocks of 4, 2, 1 periods (stride 1, 3 frames) over a 7-period buffer, oldest first
    g = np.arange(14, dtype=np.float32).reshape(1, 7, 2)
    assert history_window(3, 1, "geometric") == 7 and history_window(2, 10, "geometric") == 30
    np.testing.assert_array_equal(stack_history(g, 3, 1, "geometric")[0], [3, 4, 9, 10, 12, 13])


@REFERENCES
def test_one_frame_averaged_over_a_stride_chain_equals_single_envs(reference):
    ours, ref = _pair(2, 1, 1, obs_mode="measurement", max_time=2.0, history_stride=4, history_reduce="mean",
                      reference=reference)
    plain = make_sb3_vec_env(2, obs_mode="measurement", max_time=2.0)
    for v in (ours, ref, plain):
        v.seed(6)
    p0 = plain.reset()
    np.testing.assert_allclose(ours.reset(), p0, atol=1e-6)  # the buffer starts as 4 copies of the first frame
    np.testing.assert_allclose(ref.reset(), p0, atol=1e-6)
    a = np.full((2, 1), 0.2, np.float32)
    p1 = plain.step(a)[0]
    out1, out2 = ours.step(a), ref.step(a)
    _compare_step(*out1, *out2)
    np.testing.assert_allclose(out1[0], (3.0 * p0.astype(np.float64) + p1) / 4.0, rtol=1e-6, atol=1e-6)
    for _ in range(45):  # crosses a truncation at 40 periods
        _compare_step(*ours.step(a), *ref.step(a))
    with pytest.raises(ValueError, match="window of"):
        make_sb3_vec_env(1, history=30, history_stride=10, history_reduce="geometric")


@REFERENCES
def test_geometric_history_chain_equals_single_envs(reference):
    ours, ref = _pair(2, 2, 3, obs_mode="measurement", max_time=3.0, history_stride=2, history_reduce="geometric",
                      reference=reference)
    assert ours.observation_space.shape == (15,)
    _run_against_dummy(ours, ref, seed=4, rng_seed=3)


def test_policy_adapter_history_stride_and_action_repeat():
    """PolicyController stacks the same strided frames and decides every action_repeat calls."""
    from needle_gym.controllers.policy import PolicyController

    fake = _fake_model(15, 0.25)

    meta = {"env_kwargs": {"obs_mode": "measurement", "scenario": "paper-table3"}, "action_repeat": 2,
            "history": 3, "history_stride": 4}
    pol = PolicyController(fake, meta)
    assert pol.env_kwargs == {"obs_mode": "measurement"} and pol.uses_observations
    pol.reset(1)
    obs = [np.full((1, 5), float(i), np.float32) for i in range(13)]
    for o in obs:
        assert pol.act(o)[0] == np.float32(0.25)
    assert len(fake.seen) == 7  # calls 0, 2, ..., 12
    np.testing.assert_array_equal(fake.seen[-1][0], np.repeat([4.0, 8.0, 12.0], 5))
    np.testing.assert_array_equal(fake.seen[0][0], np.zeros(15))
    # the same with frames averaged over each stride: 12 periods, frames = means of 1-4, 5-8, 9-12
    fake.seen.clear()
    pol = PolicyController(fake, {**meta, "history_reduce": "mean"})
    pol.reset(1)
    for o in obs:
        pol.act(o)
    np.testing.assert_array_equal(fake.seen[-1][0], np.repeat([2.5, 6.5, 10.5], 5))


def test_policy_adapter_geometric_history():
    from needle_gym.controllers.policy import PolicyController

    fake = _fake_model(10)

    meta = {"env_kwargs": {"obs_mode": "measurement"}, "action_repeat": 2, "history": 2, "history_stride": 2,
            "history_reduce": "geometric"}
    pol = PolicyController(fake, meta)
    pol.reset(1)
    for i in range(7):
        pol.act(np.full((1, 5), float(i), np.float32))
    # decision at call 6: the 6-period buffer holds 1..6; blocks of 4 and 2 periods
    np.testing.assert_array_equal(fake.seen[-1][0], np.repeat([2.5, 5.5], 5))
    with pytest.raises(ValueError, match="history_reduce"):
        PolicyController(fake, {**meta, "history_reduce": "max"})


def test_history_ring_buffer_equals_a_shifted_window():
    from needle_gym.controllers.history import HistoryBuffer

    rng = np.random.default_rng(0)
    ring, shifted = HistoryBuffer(3, 7, 2), np.zeros((3, 7, 2), np.float32)
    first = rng.normal(size=(3, 2)).astype(np.float32)
    ring.fill(slice(None), first)
    shifted[:] = first[:, None]
    for t in range(30):
        obs = rng.normal(size=(3, 2)).astype(np.float32)
        ring.push(obs)
        shifted[:, :-1] = shifted[:, 1:]
        shifted[:, -1] = obs
        np.testing.assert_array_equal(ring.ordered(), shifted)
        np.testing.assert_array_equal(ring.ordered([0, 2]), shifted[[0, 2]])
        if t == 11:  # a new episode in row 1
            ring.fill([1], obs)
            shifted[1] = obs[1]


def test_action_repeat_wrapper_follows_its_documented_convention_period_by_period():
    """VecActionRepeat against the plain adapter stepped by hand: the reward and sq_err of a decision are the
    float64 sums of its own periods (cast to float32 once), an env that ends inside the decision ends it there
    (its info is that period's) and plays a = 0 for the rest; the observation is the last period's."""
    from needle_gym.rl.vec_env import VecActionRepeat

    k = 10
    wrapped = VecActionRepeat(NeedleSB3VecEnv(3, obs_mode="state", max_time=20.0), k)
    plain = NeedleSB3VecEnv(3, obs_mode="state", max_time=20.0)
    wrapped.seed(0), plain.seed(0)
    np.testing.assert_array_equal(wrapped.reset(), plain.reset())
    inside = 0
    for t in range(12):
        a = np.full((3, 1), 1.0 if t < 6 else 0.3, np.float32)
        obs, r, d, infos = wrapped.step(a)
        act, rew, sq, per = a.copy(), np.zeros(3), [0.0] * 3, [0] * 3
        ended, end_info = np.zeros(3, bool), {}
        for _ in range(k):
            o, rr, dd, ii = plain.step(act)
            assert rr.dtype == np.float64
            for i in np.flatnonzero(~ended):
                rew[i] += rr[i]
                sq[i] += ii[i]["sq_err"]
                per[i] += 1
                if dd[i]:
                    end_info[i] = ii[i]
            ended |= dd
            act[ended] = 0.0
        np.testing.assert_array_equal(obs, o)
        np.testing.assert_array_equal(r, rew.astype(np.float32))
        np.testing.assert_array_equal(d, ended)
        for i in range(3):
            assert infos[i]["sq_err"] == sq[i] and infos[i]["periods"] == per[i]
            if ended[i]:
                np.testing.assert_array_equal(infos[i]["terminal_observation"], end_info[i]["terminal_observation"])
                inside += per[i] < k
        assert r.dtype == np.float32
    assert inside >= 3


@pytest.mark.parametrize("hist", [dict(history=3, history_stride=2), dict(history=2, history_stride=3,
                                                                          history_reduce="mean"),
                                  dict(history=2, history_stride=2, history_reduce="geometric")])
def test_history_wrapper_equals_the_single_env_twin(hist):
    """VecObservationHistory on the adapter = DummyVecEnv of single envs each in the Gymnasium twin
    ObservationHistory (an independent ring per env), across terminations and truncations, terminal frames
    included."""
    from needle_gym.rl.vec_env import VecActionRepeat

    ours = make_sb3_vec_env(3, action_repeat=4, obs_mode="state", max_time=2.0, **hist)
    ref = VecActionRepeat(DummyVecEnv([lambda: _single(obs_mode="state", max_time=2.0, **hist) for _ in range(3)]),
                          4)
    seen = _run_alternating(ours, ref, seed=5, steps=30, every=5, low=-0.5)
    assert sum(int(dones.sum()) for dones, _ in seen) >= 6
