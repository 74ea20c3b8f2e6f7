"""The seam between the plant and the filters: a filter running inside the env (``obs_mode="estimate"``)."""

from __future__ import annotations

__all__ = ["make_env_estimator"]


def make_env_estimator(filter, config, batch_size, options=None):
    raise NotImplementedError("obs_mode='estimate' arrives with the filters package (issue 3)")
