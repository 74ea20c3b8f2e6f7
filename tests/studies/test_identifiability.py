"""The Cramér-Rao bound of log k' along a trajectory (needle_gym.studies.identifiability): against the Fisher
information built by brute force from the plant's own kinematics (eq. 6, needle_gym.plant.kinematics.step_full),
replayed with the recorded inputs and differentiated by central differences."""

import numpy as np
import pytest

from needle_gym.controllers import FeedbackLinearization
from needle_gym.studies.identifiability import curvature_crb
from needle_gym.studies.rollout import rollout
from needle_gym.studies.sweeps import mismatch_scenario


def _replay_x(theta, u, dt):
    """x_k of the full kinematics from theta = [x0, beta0, gamma0, log k'] under the inputs u (T,)."""
    q = np.array([theta[0], 0.0, 0.0, 0.0, theta[1], theta[2]])
    k = float(np.exp(theta[3]))
    xs = [q[0]]
    from needle_gym.plant.kinematics import step_full

    for uk in u:
        q = step_full(q, k, float(uk), dt)
        xs.append(q[0])
    return np.array(xs)


def _brute_force_sd(ro, i, P0, var, h=1e-6):
    theta = np.array([*ro.state[i, 0], np.log(ro.curvature[i, 0])])
    T1 = ro.state.shape[1]
    S = np.empty((T1, 4))
    for j in range(4):
        d = np.zeros(4)
        d[j] = h
        S[:, j] = (_replay_x(theta + d, ro.u[i], ro.dt) - _replay_x(theta - d, ro.u[i], ro.dt)) / (2 * h)
    out = np.empty(T1)
    J = np.linalg.inv(P0)
    out[0] = np.sqrt(P0[3, 3])
    for k in range(1, T1):  # the frame at t = 0 is not used (the prior already knows x to one frame)
        J = J + np.outer(S[k], S[k]) / var
        out[k] = np.sqrt(np.linalg.inv(J)[3, 3])
    return out


@pytest.mark.parametrize("ratio", [0.5, 2.0])
def test_bound_equals_the_brute_force_fisher_information(ratio):
    ro = rollout(FeedbackLinearization(curvature=ratio / 122), scenario=mismatch_scenario(ratio), n_runs=2,
                 seed=5000, max_time=30.0)
    assert ro.alive.all()
    sd = curvature_crb(ro)
    P0 = np.diag([0.02, np.radians(2) ** 2, np.radians(5) ** 2, 0.45 ** 2])
    for i in range(2):
        ref = _brute_force_sd(ro, i, P0, 0.02)
        np.testing.assert_allclose(sd[i], ref, rtol=2e-4)
    assert np.all(np.diff(sd, axis=1) <= 1e-12)  # information only accumulates (no process noise)
    assert sd[0, -1] < 0.5 * sd[0, 0]


def test_a_known_start_and_a_quieter_sensor_bound_it_lower_and_bad_input_is_named():
    ro = rollout(FeedbackLinearization(), scenario=mismatch_scenario(1.0), n_runs=2, seed=5000, max_time=20.0)
    base = curvature_crb(ro)[:, -1]
    known = curvature_crb(ro, P0=np.diag([1e-10, 1e-10, 1e-10, 0.45 ** 2]))[:, -1]
    quiet = curvature_crb(ro, variance=0.002)[:, -1]
    assert np.all(known < base) and np.all(quiet < base)
    with pytest.raises(ValueError, match="P0 must be a finite"):
        curvature_crb(ro, P0=np.eye(3))
    with pytest.raises(ValueError, match="variance must be a finite"):
        curvature_crb(ro, variance=-1.0)
    varying = rollout(FeedbackLinearization(), scenario="tissue-layers", n_runs=1, seed=5000, max_time=40.0)
    with pytest.raises(ValueError, match="constant true curvature"):
        curvature_crb(varying)
