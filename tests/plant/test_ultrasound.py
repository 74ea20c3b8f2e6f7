"""needle_gym.plant.ultrasound: the ultrasound sensor owns the measurement, its draws, and the filter's hx and R."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding

import needle_gym
from needle_gym.envs.vector import NeedleSteeringVectorEnv
from needle_gym.plant.backend import NUMPY, SCALAR
from needle_gym.plant.draws import BatchDraws, ScalarDraws, StepDraws
from needle_gym.plant.ultrasound import Ultrasound

EVERYTHING = Ultrasound(0.05, variance_deviation=0.3, breathing_amplitude=0.6, breathing_period=3.0,
                        outlier_prob=0.2, outlier_magnitude=2.0, dropout_prob=0.25, bias=0.4)


def expected_frame(s: Ultrasound, phase, x, t, noise, deviation, outlier, outlier_sign, dropout, can_drop=True):
    """The measurement model written out for one frame of floats, in the plant's order of operations."""
    var = s.variance
    if s.variance_deviation:
        var = var * (1.0 + s.variance_deviation * (2.0 * deviation - 1.0))
    if s.breathing_amplitude:
        var = var * (1.0 + s.breathing_amplitude * math.sin(2.0 * math.pi * t / s.breathing_period + phase))
    y = x + s.bias + math.sqrt(var) * noise
    if s.outlier_prob and outlier < s.outlier_prob:
        y = y + s.outlier_magnitude * (-1.0 if outlier_sign < 0.5 else 1.0)
    if s.dropout_prob and can_drop and dropout < s.dropout_prob:
        y = math.nan
    return y, var


SENSORS = [needle_gym.get_scenario(n).noise for n in needle_gym.list_scenarios()] + [EVERYTHING]


def test_draws_are_named_by_the_sensor():
    assert StepDraws._fields[:1] == Ultrasound.STEP_NORMALS == ("noise",)
    assert StepDraws._fields[2:6] == Ultrasound.STEP_UNIFORMS == ("deviation", "outlier", "outlier_sign", "dropout")
    assert StepDraws._fields == ("noise", "drift", "deviation", "outlier", "outlier_sign", "dropout", "curvature")


@pytest.mark.parametrize("sensor", SENSORS, ids=repr)
def test_measure_equals_the_written_out_model_bit_for_bit(sensor):
    draws = ScalarDraws(np.random.default_rng(3))
    batch = BatchDraws([np.random.default_rng(3)])
    phase = sensor.init(draws.episode(), SCALAR)
    batch.episode([0])
    rng = np.random.default_rng(0)
    for k in range(300):
        d, db = draws.step(), batch.step()
        x, t = float(rng.normal()), 0.05 * (k + 1)
        want = expected_frame(sensor, phase, x, t, *d[:1], *d[2:6], can_drop=k > 0)
        got = sensor.measure(phase, (x, 0.0, 0.0, 0.0, 0.0, 0.0), t, d, SCALAR, can_drop=k > 0)
        assert np.array(got).tobytes() == np.array(want).tobytes()
        arr = sensor.measure(np.array([phase]), np.array([[x], [0.0], [0.0], [0.0], [0.0], [0.0]]), t, db, NUMPY,
                             can_drop=k > 0)
        assert np.array(arr).ravel().tobytes() == np.array(want).tobytes()


def test_single_env_frames_are_the_sensors_from_the_env_draws():
    """Twin generator: what the env reports as its measurement is the sensor's frame of its true x."""
    sc = needle_gym.get_scenario("outliers-dropouts").with_(noise=EVERYTHING)
    env = gym.make("NeedleSteering-v0", scenario=sc, obs_mode="measurement").unwrapped
    _, info = env.reset(seed=12)
    twin = ScalarDraws(seeding.np_random(12)[0])
    phase = EVERYTHING.init(twin.episode(), SCALAR)
    d = twin.step()
    want = expected_frame(EVERYTHING, phase, info["full_state"][0], 0.0, *d[:1], *d[2:6], can_drop=False)
    assert (info["measurement"], info["noise_variance"]) == want
    held = info["measurement"]
    dropped = 0
    for _ in range(200):
        _, _, term, trunc, info = env.step(np.array([0.3], dtype=np.float32))
        d = twin.step()
        y, var = expected_frame(EVERYTHING, phase, info["full_state"][0], info["t"], *d[:1], *d[2:6])
        assert info["noise_variance"] == var
        assert info["measurement_fresh"] == (not math.isnan(y))
        assert info["measurement"] == y or (math.isnan(y) and info["measurement"] == held)  # dropped: last frame
        held = info["measurement"]
        dropped += math.isnan(y)
        if term or trunc:  # 152 steps: the tip leaves the safe band
            break
    assert 20 < dropped < 90  # dropout_prob = 0.25


def test_the_filters_hx_and_R_are_the_sensors():
    sc = needle_gym.get_scenario("breathing")
    env = gym.make("NeedleSteering-v0", scenario=sc).unwrapped
    venv = NeedleSteeringVectorEnv(3, scenario=sc.with_(noise=Ultrasound(0.3)))
    for f, sensor in ((env.estimator.filter, sc.noise), (venv.estimator.filter, Ultrasound(0.3))):
        assert f.hx is Ultrasound.hx
        np.testing.assert_array_equal(f.R, np.broadcast_to(sensor.R, f.R.shape))
    assert Ultrasound(0.3).R.shape == (1, 1) and Ultrasound(0.3).R[0, 0] == 0.3


@pytest.mark.parametrize("kwargs, name", [
    ({"variance": 0.0}, "variance"), ({"dropout_prob": 1.5}, "dropout_prob"),
    ({"variance_deviation": 1.0}, "variance_deviation"), ({"breathing_period": 0.0}, "breathing_period"),
    ({"bias": math.inf}, "bias"),
])
def test_bad_settings_raise_naming_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        Ultrasound(**kwargs)
