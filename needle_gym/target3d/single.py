"""``NeedleTarget3D-v0``: steer a bevel-tip needle in 3-D to a target at depth, past obstacles (one env)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from needle_gym.target3d.vector import NeedleTarget3DVectorEnv

__all__ = ["NeedleTarget3DEnv"]


class NeedleTarget3DEnv(gym.Env):
    """Steer a flexible bevel-tip needle, inserted at 1 mm/s, to a target sphere at 60-120 mm depth.

    ## Description
    The full kinematics of eq. 6 (Lou, Zhang & Liang 2022) in 3-D with duty-cycled rotation (Minhas et al. 2007): the
    action sets the bevel's rotation rate and the share of each period spent spinning, which scales the needle's
    curvature from ``k'`` (no spinning) to 0 (straight). The true curvature ``k'`` follows the scenario's model
    (unknown to the controller), a transverse ultrasound frame gives the lateral tip position with noise, outliers
    and dropouts, and spherical obstacles may lie across the way. Scenarios:
    :func:`~needle_gym.target3d.scenarios.list_scenarios3d` (``open``, ``obstacles``, ``curvature-unknown``,
    ``tissue-layers``, ``outliers-dropouts``); the plant and its duty-cycling model: :mod:`needle_gym.target3d.task`.

    ## Action Space
    ``Box([-1, 0], [1, 1], (2,), float32)``:

    | index | action | unit |
    |---|---|---|
    | 0 | bevel rotation rate / ``u_max`` (3 rad/s) | - |
    | 1 | duty cycle ``d``: curvature ``(1 - d) k'`` | - |

    Actions outside the box are clipped.

    ## Observation Space
    ``Box(float32)``; :func:`~needle_gym.target3d.vector.observation_names` names the entries. ``obs_mode="state"``
    (17): the tip less the target's centre (mm), ``alpha, beta`` (rad), ``sin gamma, cos gamma``, each obstacle's
    centre less the tip and its radius (mm; zeros for an absent one), the previous action. ``"estimate"`` (22, or 24
    with ``estimate_curvature=True``): the same from the filter's estimate, then the sds of ``x, y, alpha, beta,
    gamma`` (and ``k_hat / k``, the sd of ``log k_hat``). ``"measurement"`` (14): the last frame less the target's
    lateral position, whether a frame came this period, the insertion length less the target's depth, the
    obstacles relative to ``(frame, insertion length)``, the previous action.

    ## Rewards
    Each period: the progress toward the target's centre (mm) less ``action_cost`` (0.01) times ``action[0]^2``.
    On reaching the target's depth: ``success_bonus`` (10) if the crossing point lies inside the target sphere
    (radius 1.5 mm), less the targeting error (mm). Touching an obstacle or leaving the workspace: ``-100``.

    ## Starting State
    The entry at the origin heading +z with ``gamma = 0``, perturbed by the scenario's ``start_std``; the target
    and the obstacles drawn per episode (:mod:`needle_gym.target3d.scenarios`).

    ## Episode End
    Terminated when the tip reaches the target's depth (``info["reached"]``, ``info["success"]``,
    ``info["targeting_error"]`` in mm, a key of that step only), touches an obstacle (``info["obstacle_hit"]``) or
    leaves the workspace (``|x|, |y| > 40 mm`` or the heading more than 80 deg from +z: ``info["out_of_workspace"]``).
    Truncated after the scenario's horizon (400 s) or ``max_episode_steps``.

    ## Arguments
    ``scenario`` (name or :class:`~needle_gym.target3d.scenarios.Target3DScenario`), ``obs_mode``, ``filter`` (a
    preset of :func:`needle_gym.filters.list_filters` or a factory; default ``"robust-ukf"``), ``filter_options``,
    ``estimate_curvature``, ``max_episode_steps`` and the task's settings (:class:`~needle_gym.target3d.task.
    Task3DConfig`: ``dt``, ``u_max``, ``action_cost``, ...).

    ## Vectorized environment
    ``gym.make_vec("NeedleTarget3D-v0", num_envs=N)`` gives the native batch
    (:class:`~needle_gym.target3d.vector.NeedleTarget3DVectorEnv`): env i equals this env seeded ``s + i``.

    ## Version History
    * v0: first version.

    Example::

        >>> import gymnasium as gym, needle_gym
        >>> env = gym.make("NeedleTarget3D-v0", scenario="open", obs_mode="state")
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, env.action_space.shape
        ((17,), (2,))
    """

    metadata = {"render_modes": []}

    def __init__(self, **kwargs):
        self._core = NeedleTarget3DVectorEnv(1, **kwargs)
        self.config = self._core.config
        self.obs_mode = self._core.obs_mode
        self.observation_space = self._core.single_observation_space
        self.action_space = self._core.single_action_space
        self.render_mode = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"options must be None or empty (no reset options yet), got options={options!r}")
        core = self._core
        if seed is not None or core._draws is None:
            core.reseed_row(0, self.np_random)
        core._last = None
        core._reset_rows(np.arange(1))
        return core._observation()[0], _row(core._info())

    def step(self, action):
        core = self._core
        if core._draws is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 2 finite numbers [rotation in [-1, 1], duty cycle in [0, 1]], got "
                             f"{action!r}")
        reward, term, trunc = core._advance(a[None], np.zeros(0, dtype=np.intp))
        return core._observation()[0], float(reward[0]), bool(term[0]), bool(trunc[0]), _row(core._info())


def _row(info: dict) -> dict:
    """Row 0 of the batch's info: floats and bools for its scalars, arrays for the rest; ``targeting_error`` only on
    the step that reaches the target's depth (the batch's NaN elsewhere)."""
    out = {}
    for k, v in info.items():
        v = v[0]
        out[k] = v.item() if np.ndim(v) == 0 else v
    if not out["reached"]:
        del out["targeting_error"]
    return out
