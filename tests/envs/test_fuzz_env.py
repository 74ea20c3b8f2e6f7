"""Hypothesis fuzzing of the envs' public API (issue 13, "Fuzzing and soak"; the filters': test_fuzz_filters.py).

``gym.make("NeedleSteering-v0", **kwargs)``, ``gym.make_vec(..., num_envs=2, **kwargs)`` (the native vector env,
make_vec's default mode) and ``NeedleSB3VecEnv(2, **kwargs)`` get constructor kwargs drawn from valid and invalid
values of every real kwarg (wrong types, NaN/inf, huge and tiny numbers, unknown keys), then reset seeds and options
and actions of every shape and dtype (str, complex, bool, object, NaN/inf, 1e300). The property
(:mod:`needle_gym.envs.inputs`, the env docstring's Arguments and Episode End): each call either raises ``TypeError`` /
``ValueError`` whose message names the argument (or ``RuntimeError`` for a step of a finished episode), or succeeds
and returns finite observations inside ``observation_space`` and finite rewards.

One exception is Gymnasium's, not ours: ``gym.make(..., render_mode=<not a str>)`` raises ``AttributeError`` in
``gymnasium.envs.registration.make`` (``render_mode.endswith``) before the env is built; there the env class itself
is checked (it raises ``ValueError``).
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import needle_gym
from needle_gym.envs.single import NeedleSteeringEnv
from needle_gym.rl.vec_env import NeedleSB3VecEnv

FUZZ = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
N = 2
JUNK = st.sampled_from([None, True, "0.5", "abc", math.nan, math.inf, -math.inf, 0, -1, 1e300, 1e-300, 5e-324,
                        2**70, [0.5], {"a": 1}, np.float32(0.5), 1 + 2j, object()])
VALID = {  # real values of the real kwargs
    "scenario": st.sampled_from(needle_gym.list_scenarios()),
    "obs_mode": st.sampled_from(["estimate", "measurement", "state"]),
    "filter": st.sampled_from(["ukf", "asvd-ukf", "ekf"]),
    "include_cov": st.booleans(),
    "u_max": st.floats(1e-3, 20.0),
    "reference": st.sampled_from(["regulate", "step", "sinusoid"]),
    "estimate_curvature": st.booleans(),
    "render_mode": st.sampled_from([None, "rgb_array"]),
    "dt": st.floats(0.01, 1.0),
    "substeps": st.integers(1, 3),
    "x_limit": st.floats(1.0, 999.0),
    "angle_limit_deg": st.floats(20.0, 89.9),
    "x_scale": st.floats(1e-3, 1e3),
    "action_cost": st.floats(0.0, 1e6),
    "max_time": st.sampled_from([None, 0.5, 2.0]),
}
INVALID = {
    "scenario": st.sampled_from(["nope", 3, {"name": "nominal", "horizon": -1.0}, {"colour": 1}]),
    "obs_mode": st.sampled_from(["STATE", "", 0]),
    "filter": st.sampled_from(["nope", 3]),
    "render_mode": st.sampled_from(["human-ish", "rgb", 0]),
    "u_max": st.sampled_from([1e300, -0.5]),
    "dt": st.sampled_from([5.0, 1e-300, -0.05]),
    "substeps": st.sampled_from([0, 2.5, 2**70, math.inf]),
    "x_limit": st.sampled_from([1e300, 1e4]),
    "x_scale": st.sampled_from([1e-300, 5e-324]),
    "filter_options": st.sampled_from([{"nope": 1}, "abc", 3]),
}
NAMES = tuple(VALID) + ("filter_options",)


@st.composite
def env_kwargs(draw):
    """A few kwargs, each valid, invalid or junk; sometimes an unknown key."""
    names = draw(st.lists(st.sampled_from(NAMES), max_size=4, unique=True))
    kw = {}
    for name in names:
        kinds = ["junk"] + (["valid"] * 2 if name in VALID else []) + (["invalid"] if name in INVALID else [])
        kind = draw(st.sampled_from(kinds))
        kw[name] = draw(JUNK if kind == "junk" else VALID[name] if kind == "valid" else INVALID[name])
    if draw(st.integers(0, 9)) == 0:
        kw[draw(st.sampled_from(["foo", "obs", "u_maxx", "num_envs"]))] = 1
    kw.setdefault("max_time", 1.0)  # short episodes: resets and the step after the end come up
    if kw.get("obs_mode", "estimate") == "estimate" and "filter" not in kw:
        kw["filter"] = "ukf"  # the cheap filter (the default asvd-ukf is fuzzed through VALID)
    return kw


ACTIONS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(["0.3", 1 + 0j, True, None, object(), [0.1, [0.2]], np.datetime64(0, "s"), 10**400]),
    st.integers(-3, 3).flatmap(lambda k: st.sampled_from([np.float32, np.float64, np.int64, np.bool_, np.complex64,
                                                          np.str_, object]).map(
        lambda dt: np.full((k,) if k > 0 else (), 0.5 if dt is not np.str_ else "0.5", dtype=dt))),
    st.lists(st.floats(-1e300, 1e300), min_size=0, max_size=4).map(np.array),
    st.sampled_from([np.zeros((N, 1), np.float32), np.zeros((1, N)), np.zeros((N, 2)), np.full((N, 1), np.nan),
                     np.full(N, 1e300), np.full((N, 1), 0.5, np.float16), np.zeros((1,), np.float32)]),
)
OPTIONS = st.one_of(
    st.none(), st.sampled_from([[], "start_state", 3, {"nope": 1}, {"start_state": None}, {"reset_mask": [1, 0]},
                                {"reset_mask": np.array([True, False])}, {"start_state": "abc"}]),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=6).map(
        lambda v: {"start_state": v}),
    st.sampled_from([(N, 3), (3,), (1, 3), (N, 4)]).map(lambda s: {"start_state": np.full(s, 0.1)}),
)
SEEDS = st.sampled_from([None, 0, 7, -1, 1.5, True, "1", [1, 2], [3], 2**64])


def _named(err: Exception, *names: str) -> bool:
    msg = str(err)
    return any(n in msg for n in names)


def _check_out(env, out, kind: str):
    """A reset's or step's output: finite observations inside the space, finite rewards."""
    obs = out if kind == "sb3" and not isinstance(out, tuple) else out[0]
    assert np.isfinite(obs).all(), obs
    if kind != "sb3":
        assert obs in env.observation_space, (obs, env.observation_space)
    if isinstance(out, tuple) and len(out) >= 4:  # a step: (obs, reward, ...)
        assert np.isfinite(np.asarray(out[1], dtype=float)).all(), out


def _make(kind, kw):
    if kind == "single":
        if "render_mode" in kw and not (kw["render_mode"] is None or isinstance(kw["render_mode"], str)):
            return NeedleSteeringEnv(**kw)  # gym.make itself raises AttributeError on a non-str render_mode
        # Gymnasium's PassiveEnvChecker breaks when the first reset raised (its first step unpacks the missing
        # reset output: TypeError); the checker itself is run in test_gymnasium_generic.py
        return gym.make("NeedleSteering-v0", disable_env_checker=True, **kw)
    if kind == "vector":
        return gym.make_vec("NeedleSteering-v0", num_envs=N, **kw)
    return NeedleSB3VecEnv(N, **kw)


def _call(fn, *names):
    """``fn()``, or None when it raised a documented error naming one of ``names``."""
    try:
        return fn()
    except (TypeError, ValueError) as err:
        assert _named(err, *names), f"{type(err).__name__} does not name {names}: {err}"
    except RuntimeError as err:  # the one documented RuntimeError: a step of a finished episode / before reset
        assert "reset" in str(err), err
    return None


@pytest.mark.parametrize("kind", ["single", "vector", "sb3"])
@FUZZ
@given(kw=env_kwargs(), seed=SEEDS, options=OPTIONS, actions=st.lists(ACTIONS, min_size=1, max_size=6))
def test_fuzz_env_api(kind, kw, seed, options, actions):
    names = [k for k in kw if k not in ("max_time", "filter")] + ["max_time", "filter", "episode", "scenario",
                                                                   "limit"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium's passive checker warns on bad actions; errors are what count
        env = _call(lambda: _make(kind, kw), *names)
        event("built" if env is not None else "refused")
        if env is None:
            return
        if kind == "sb3":
            _call(lambda: env.seed(seed), "seed")
            _call(lambda: env.set_options(options), "options")
            out = _call(env.reset, "seed", "options", "start_state")
            if out is None:
                env.seed(0)
                env.set_options(None)
                out = env.reset()
        else:
            out = _call(lambda: env.reset(seed=seed, options=options), "seed", "options", "start_state", "reset_mask")
            if out is None:
                out = env.reset(seed=0)
        _check_out(env, out, kind)
        for a in actions + [env.action_space.sample()] * 12:
            out = _call(lambda a=a: env.step(a), "action")
            if out is not None:
                _check_out(env, out, kind)
                if kind == "single" and (out[2] or out[3]):
                    with pytest.raises(RuntimeError, match="reset"):
                        env.step(env.action_space.sample())
                    env.reset()
        env.close()


@pytest.mark.parametrize("kind", ["single", "vector", "sb3"])
def test_ragged_actions_are_named(kind):
    """Found by the fuzzing: NumPy's 'inhomogeneous shape' ValueError came out unnamed."""
    env = _make(kind, {"obs_mode": "state"})
    env.reset() if kind == "sb3" else env.reset(seed=0)
    with pytest.raises(ValueError, match="ragged action"):
        env.step([0.1, [0.2]])


@pytest.mark.parametrize("options, exc", [(3, TypeError), ([{}], TypeError), ({"nope": 1}, ValueError),
                                            ([{"start_state": [1e9, 0, 0]}] * N, ValueError)])
def test_sb3_set_options_are_checked_when_set(options, exc):
    """Found by the fuzzing: set_options(3) gave "'int' object is not iterable" at the next reset."""
    v = NeedleSB3VecEnv(N, obs_mode="state")
    with pytest.raises(exc, match="options"):
        v.set_options(options)
    v.reset()  # nothing was stored


# -- the failing examples the fuzzing found, kept as explicit regressions ---------------------------------------
@pytest.mark.parametrize("kw, exc, words", [
    (dict(dt=5e-324), ValueError, "dt"),  # was OverflowError: int(round(horizon / dt)) of inf
    (dict(dt=1e300), ValueError, "dt"),  # was a -inf observation and reward
    (dict(substeps=math.inf), ValueError, "substeps"),  # was OverflowError
    (dict(substeps=2**70), ValueError, "substeps"),  # was a hang (2**70 RK4 steps a period)
    (dict(substeps="abc"), ValueError, "substeps"),  # was "invalid literal for int()"
    (dict(substeps=None), ValueError, "substeps"),  # was "int() argument must be ..."
    (dict(x_limit=1e300), ValueError, "x_limit"),  # was OverflowError (worst_reward)
    (dict(x_scale=5e-324), ValueError, "x_scale"),  # was a -inf reward
    (dict(u_max=1e300), ValueError, "u_max"),  # was a -inf observation
    (dict(u_max=2.0**70), ValueError, "u_max"),  # was gamma = -5.9e19 rad, outside observation_space
    (dict(angle_limit_deg="80"), TypeError, "angle_limit_deg"),  # was "must be real number, not str"
    (dict(action_cost=None), TypeError, "action_cost"),  # was "must be real number, not NoneType"
    (dict(max_time="1"), TypeError, "max_time"),  # was "must be real number, not str"
    (dict(u_max=True), TypeError, "u_max"),  # a bool was taken as 1 rad/s
    (dict(filter_options=3), TypeError, "filter_options"),  # was "'int' object is not iterable"
    (dict(filter_options="abc"), TypeError, "filter_options"),  # was "dictionary update sequence element"
    (dict(filter_options={"nope": 1}), ValueError, "filter_options"),  # the filters' message, now with the kwarg
    (dict(scenario={"name": "nominal", "start": [1e300, 0.0, 0.0]}), ValueError, "start"),  # was an inf obs
])
@pytest.mark.parametrize("kind", ["single", "vector", "sb3"])
def test_found_constructor_inputs_are_named(kind, kw, exc, words):
    with pytest.raises(exc, match=words):
        _make(kind, {"obs_mode": "state", **kw} if "filter_options" not in kw else kw)


@pytest.mark.parametrize("kind", ["single", "vector"])
def test_start_state_outside_the_safe_region_is_refused(kind):
    env = _make(kind, {"obs_mode": "state"})
    with pytest.raises(ValueError, match="start_state.*safe region"):  # was an inf observation (float32 of 1e300)
        env.reset(options={"start_state": [1e300, 0.0, 0.0]})
    with pytest.raises(ValueError, match="start_state.*safe region"):
        env.reset(options={"start_state": [0.0, 0.0, 1.5]})  # past angle_limit (80 deg)
    env.reset(options={"start_state": [14.9, 0.0, -1.39]})  # inside: fine


@pytest.mark.parametrize("kind", ["single", "vector"])
def test_the_fastest_rotation_ends_inside_the_observation_space(kind):
    """The u_max bound (pi/2 rad a period) keeps gamma within +-pi on the step that ends the episode, from the edge
    of the safe region: |gamma| <= 80 deg + 90 deg + the curvature term. (u_max = 2**70 gave -5.9e19 rad.)"""
    env = _make(kind, {"obs_mode": "state", "u_max": math.pi / 2 / 0.05})
    for sign in (1, -1):
        env.reset(seed=0, options={"start_state": [0.0, 0.0, sign * 1.396]})
        obs, _, term, _, info = env.step(sign * np.ones((1,) if kind == "single" else (N, 1), np.float32))
        assert np.all(term) and obs in env.observation_space
        assert np.all(np.abs(info["state"][..., 2]) > 2.9)  # the whole quarter turn, just inside +-pi
    with pytest.raises(ValueError, match="u_max"):
        _make(kind, {"obs_mode": "state", "u_max": math.pi / 2 / 0.05 * 1.001})


@pytest.mark.parametrize("kind", ["single", "vector", "sb3"])
@pytest.mark.parametrize("seed", [-1, 1.5, "1", True, [1, -2]])
def test_bad_seeds_are_named(kind, seed):
    """Found by the fuzzing: seed=-1 raised gymnasium.error.Error (not a ValueError), NeedleSB3VecEnv.seed("1") a
    TypeError from ``"1" + 0``."""
    env = _make(kind, {"obs_mode": "state"})
    with pytest.raises(ValueError, match="seed"):
        env.seed(seed) if kind == "sb3" else env.reset(seed=seed)


@pytest.mark.parametrize("kind", ["single", "vector", "sb3"])
def test_a_numpy_integer_seed_is_a_seed(kind):
    """parse_seed accepts a NumPy integer; the single env passed it on to Gymnasium's seeding, which takes a Python
    int only ("Seed must be a python integer"): it now gets int(seed), the same draws as the int."""
    kw = {"obs_mode": "state", "scenario": "wide-start"}  # a random start: the first observation shows the seed
    a, b, c = (_make(kind, kw) for _ in range(3))
    if kind == "sb3":
        a.seed(np.int64(7)), b.seed(7), c.seed(8)
        oa, ob, oc = a.reset(), b.reset(), c.reset()
    else:
        oa, ob, oc = a.reset(seed=np.int64(7))[0], b.reset(seed=7)[0], c.reset(seed=8)[0]
    np.testing.assert_array_equal(oa, ob)
    assert not np.array_equal(oa, oc)
