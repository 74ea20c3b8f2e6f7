"""The settings the single and the vector env share: one keyword list, one set of defaults and checks."""

from __future__ import annotations

import difflib
import inspect
import math

import numpy as np

from needle_gym.controllers.references import make_reference
from needle_gym.envs.spaces import check_obs_mode, observation_names, observation_space
from needle_gym.estimation.estimator import make_env_estimator
from needle_gym.plant.checks import real_setting
from needle_gym.plant.scenarios import scenario_from_arg
from needle_gym.plant.step import PlantConfig

__all__ = ["configure_env", "ENV_KWARGS", "DEFAULT_FILTER"]

#: the in-env filter of ``obs_mode="estimate"`` when ``filter=`` is not given (a preset of
# ``needle_gym.filters.list_filters()``)
DEFAULT_FILTER = "asvd-ukf"
#: the filter settings, which only ``obs_mode="estimate"`` uses (given with another mode: ValueError)
_ESTIMATE_ONLY = ("filter", "filter_options", "include_cov")


def configure_env(env, batch_size: int, **settings):
    """Check the env's keyword arguments (see :class:`~needle_gym.envs.single.NeedleSteeringEnv`, section Arguments) and
    set ``config, scenario, obs_mode, include_cov, estimate_curvature, reference, render_mode, u_max,
    observation_names`` and the in-env filter ``estimator`` (for ``batch_size`` envs) on ``env``; return the
    single observation space.

    An unknown keyword is a ``TypeError`` naming it, the closest valid one and all of :data:`ENV_KWARGS` (plus the
    env class's own ``OWN_KWARGS``, e.g. the vector env's ``num_envs``)."""
    unknown = [k for k in settings if k not in ENV_KWARGS]
    if unknown:
        valid = tuple(getattr(env, "OWN_KWARGS", ())) + ENV_KWARGS
        hints = [f"{k!r} (did you mean {m[0]!r}?)" if (m := difflib.get_close_matches(k, valid, 1)) else repr(k)
                 for k in unknown]
        raise TypeError(f"{type(env).__name__} got unexpected keyword argument(s) {', '.join(hints)}; its keyword "
                        f"arguments are: {', '.join(valid)}")
    return _configure(env, batch_size, **settings)


def _configure(
    env,
    batch_size: int,
    *,
    scenario="paper-table3",
    obs_mode: str = "estimate",
    reference="regulate",
    render_mode: str | None = None,
    dt: float = 0.05,
    substeps: int = 1,
    u_max: float = 0.5,
    x_limit: float = 15.0,
    angle_limit_deg: float = 80.0,
    x_scale: float = 1.0,
    action_cost: float = 0.01,
    max_time: float | None = None,
    filter=None,
    filter_options: dict | None = None,
    include_cov: bool = False,
    estimate_curvature: bool = False,
):
    obs_mode = check_obs_mode(obs_mode)
    if obs_mode != "estimate":
        given = {k: v for k, v in (("filter", filter), ("filter_options", filter_options)) if v is not None}
        if include_cov is not None and include_cov is not False and include_cov is not np.False_:
            given["include_cov"] = include_cov
        if given:
            raise ValueError(f"{', '.join(f'{k}={v!r}' for k, v in given.items())} only applies to "
                             f"obs_mode='estimate' (the in-env filter), got obs_mode={obs_mode!r}: leave "
                             f"{', '.join(_ESTIMATE_ONLY)} out or use obs_mode='estimate'")
    if not isinstance(include_cov, (bool, np.bool_)):
        raise ValueError(f"include_cov must be True or False, got include_cov={include_cov!r}")
    angle_limit = math.radians(real_setting("angle_limit_deg", angle_limit_deg, "an angle in (0, 90) deg"))
    env.config = PlantConfig(
        scenario=scenario_from_arg(scenario), dt=dt, substeps=substeps, u_max=u_max, x_limit=x_limit,
        angle_limit=angle_limit, x_scale=x_scale, action_cost=action_cost, max_time=max_time,
    )
    env.scenario = env.config.scenario
    env.obs_mode = obs_mode
    env.include_cov = bool(include_cov)
    if not isinstance(estimate_curvature, (bool, np.bool_)):
        raise ValueError(f"estimate_curvature must be True or False, got estimate_curvature={estimate_curvature!r}")
    if estimate_curvature and env.obs_mode != "estimate":
        raise ValueError(f"estimate_curvature=True needs obs_mode='estimate' (the in-env filter estimates the "
                         f"curvature), got obs_mode={env.obs_mode!r}")
    env.estimate_curvature = aug = bool(estimate_curvature)
    env.reference = make_reference(reference)
    modes = env.metadata["render_modes"]
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"render_mode must be None or one of {modes}, got render_mode={render_mode!r}")
    env.render_mode = render_mode
    env.u_max = env.config.u_max
    env.observation_names = observation_names(env.obs_mode, env.include_cov, aug)
    env.estimator = (
        make_env_estimator(DEFAULT_FILTER if filter is None else filter, env.config, batch_size, filter_options,
                           estimate_curvature=aug, rows=getattr(env, "SCALAR_MAX_ENVS", 0) >= batch_size)
        if env.obs_mode == "estimate" else None
    )
    return observation_space(env.obs_mode, env.include_cov, aug)


#: the keyword arguments of the single and the vector env (the vector env's own: its ``OWN_KWARGS``)
ENV_KWARGS = tuple(inspect.signature(_configure).parameters)[2:]
